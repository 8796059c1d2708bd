"""all-MiniLM-L6-v2 (a sentence-transformers BERT encoder) in Flax: token ids [B, N] -> sentence features [B, C].

Axis letters: B batch (captions), N token positions, D width, H heads, E head width, F intermediate width,
C sentence feature width (= D).

BERT as transformers' BertModel computes it (post-LayerNorm blocks, exact erf GELU, LayerNorm eps 1e-12): word +
position + token-type (all type 0) embeddings and a LayerNorm, then per layer x = LN(x + attention(x)),
x = LN(x + output(gelu(intermediate(x)))), attention over the non-padding positions only. The sentence feature is
the mean of the last hidden states over the attention mask, then L2-normalised (sentence-transformers' Pooling
and Normalize modules; docs/TEXT_ENCODERS.md). Parameter names mirror the safetensors keys, so
convert/minilm.py reads like a diff against them. The tokenizer is t2mjax.text.sentence_tokenizer.
"""

import dataclasses
import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from t2mjax.core import buckets
from t2mjax.core.attention import attend
from t2mjax.core import shapes
from t2mjax.core.config import DictConfig

PRECISIONS = ("default", "high", "highest")
POOLINGS = ("mean",)  # the pooling modes implemented (1_Pooling/config.json's pooling_mode_*_tokens)
NORMALIZE_EPS = 1e-12  # torch.nn.functional.normalize's default, which sentence-transformers' Normalize uses


@dataclasses.dataclass(frozen=True)
class MiniLMConfig(DictConfig):
    """The encoder's sizes; the defaults are all-MiniLM-L6-v2's (config.json, sentence_bert_config.json)."""

    vocab_size: int = 30522
    max_positions: int = 512  # position embeddings
    type_vocab_size: int = 2
    width: int = 384
    heads: int = 12
    layers: int = 6
    intermediate: int = 1536
    layer_norm_eps: float = 1e-12
    max_seq_length: int = 256  # longer captions are truncated to this many tokens, [CLS] and [SEP] included
    pad_id: int = 0
    pooling: str = "mean"
    normalize: bool = True
    # fp32 parity with PyTorch needs full-precision matmuls on accelerators that default to TF32/bf16.
    matmul_precision: str = "highest"

    def __post_init__(self):
        for name in ("vocab_size", "max_positions", "type_vocab_size", "width", "heads", "layers", "intermediate",
                     "max_seq_length"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"MiniLMConfig.{name}: must be a positive int, got {value!r}")
        if self.width % self.heads:
            raise ValueError(f"MiniLMConfig.width: {self.width} must be divisible by heads = {self.heads}")
        if self.max_seq_length > self.max_positions:
            raise ValueError(f"MiniLMConfig.max_seq_length: {self.max_seq_length} must be <= max_positions = "
                             f"{self.max_positions}")
        if isinstance(self.pad_id, bool) or not isinstance(self.pad_id, int) or not 0 <= self.pad_id < self.vocab_size:
            raise ValueError(f"MiniLMConfig.pad_id: must be an int in [0, {self.vocab_size}), got {self.pad_id!r}")
        if not isinstance(self.layer_norm_eps, float) or not 0 < self.layer_norm_eps < 1e-2:
            raise ValueError(f"MiniLMConfig.layer_norm_eps: must be a float in (0, 0.01), got {self.layer_norm_eps!r}")
        if self.pooling not in POOLINGS:
            raise ValueError(f"MiniLMConfig.pooling: must be one of {list(POOLINGS)}, got {self.pooling!r}")
        if not isinstance(self.normalize, bool):
            raise ValueError(f"MiniLMConfig.normalize: must be a bool, got {self.normalize!r}")
        if self.matmul_precision not in PRECISIONS:
            raise ValueError(f"MiniLMConfig.matmul_precision: must be one of {list(PRECISIONS)}, got "
                             f"{self.matmul_precision!r}")


ALL_MINILM_L6_V2 = MiniLMConfig()


def layer_norm(cfg, name="LayerNorm"):
    # Two-pass variance, as torch computes it (see t2mjax.text.clip.layer_norm).
    return nn.LayerNorm(epsilon=cfg.layer_norm_eps, use_fast_variance=False, name=name)


def dense(features, name):
    # BERT's initialiser (initializer_range 0.02); converted weights replace it.
    return nn.Dense(features, kernel_init=nn.initializers.normal(0.02), name=name)


class SelfAttention(nn.Module):
    """BertSelfAttention: separate query/key/value projections, padding keys masked out."""

    cfg: MiniLMConfig

    @nn.compact
    def __call__(self, x_BND, mask_BN):
        cfg = self.cfg
        split_heads = lambda y: y.reshape(y.shape[:-1] + (cfg.heads, cfg.width // cfg.heads))  # noqa: E731
        query_BNHE, key_BNHE, value_BNHE = (split_heads(dense(cfg.width, name)(x_BND))
                                            for name in ("query", "key", "value"))
        out_BNHE = attend(query_BNHE, key_BNHE, value_BNHE, mask=mask_BN[:, None, None, :])
        return out_BNHE.reshape(x_BND.shape)


class AddNorm(nn.Module):
    """BertSelfOutput / BertOutput: LayerNorm(residual + dense(x))."""

    cfg: MiniLMConfig

    @nn.compact
    def __call__(self, x, residual_BND):
        return layer_norm(self.cfg)(residual_BND + dense(self.cfg.width, "dense")(x))


class Attention(nn.Module):
    cfg: MiniLMConfig

    @nn.compact
    def __call__(self, x_BND, mask_BN):
        return AddNorm(self.cfg, name="output")(SelfAttention(self.cfg, name="self")(x_BND, mask_BN), x_BND)


class Intermediate(nn.Module):
    cfg: MiniLMConfig

    @nn.compact
    def __call__(self, x_BND):
        return jax.nn.gelu(dense(self.cfg.intermediate, "dense")(x_BND), approximate=False)  # hidden_act "gelu"


class Layer(nn.Module):
    cfg: MiniLMConfig

    @nn.compact
    def __call__(self, x_BND, mask_BN):
        x_BND = Attention(self.cfg, name="attention")(x_BND, mask_BN)
        return AddNorm(self.cfg, name="output")(Intermediate(self.cfg, name="intermediate")(x_BND), x_BND)


class Embeddings(nn.Module):
    cfg: MiniLMConfig

    @nn.compact
    def __call__(self, ids_BN):
        cfg = self.cfg
        embed = functools.partial(nn.Embed, features=cfg.width, embedding_init=nn.initializers.normal(0.02))
        words_BND = embed(cfg.vocab_size, name="word_embeddings")(ids_BN)
        positions_ND = embed(cfg.max_positions, name="position_embeddings")(jnp.arange(ids_BN.shape[1]))
        type_zero_D = embed(cfg.type_vocab_size, name="token_type_embeddings")(jnp.zeros((), jnp.int32))
        return layer_norm(cfg)(words_BND + positions_ND + type_zero_D)


class MiniLM(nn.Module):
    """token ids [B, N] and their attention mask [B, N] -> sentence features [B, C] (pooled, normalised)."""

    cfg: MiniLMConfig

    @nn.compact
    def __call__(self, ids_BN, mask_BN):
        cfg = self.cfg
        x_BND = Embeddings(cfg, name="embeddings")(ids_BN)
        for index in range(cfg.layers):
            x_BND = Layer(cfg, name=f"layer_{index}")(x_BND, mask_BN)
        weights_BN1 = mask_BN[..., None].astype(x_BND.dtype)
        # sentence-transformers clamps the token count at 1e-9: an all-padding row pools to zeros, not NaN.
        pooled_BD = (x_BND * weights_BN1).sum(1) / jnp.maximum(weights_BN1.sum(1), 1e-9)
        if not cfg.normalize:
            return pooled_BD
        return pooled_BD / jnp.maximum(jnp.linalg.norm(pooled_BD, axis=-1, keepdims=True), NORMALIZE_EPS)


def init(key, cfg):
    """Random variables {'params': ...} for `cfg`."""
    ids = jnp.zeros((1, 8), jnp.int32)
    return MiniLM(cfg).init(key, ids, jnp.ones(ids.shape, bool))


def abstract(cfg):
    """ShapeDtypeStructs of `init`'s tree: what converters and loaders validate against."""
    return shapes.init_shapes(init, cfg)


@functools.partial(jax.jit, static_argnums=1)
def _encode(variables, cfg, ids_BN, mask_BN):
    with jax.default_matmul_precision(cfg.matmul_precision):
        return MiniLM(cfg).apply(variables, ids_BN, mask_BN).astype(jnp.float32)


def encode_text(variables, cfg, ids_BN: Int[Array, "B N"], mask_BN: Bool[Array, "B N"]) -> Float[Array, "B C"]:
    """Sentence features float32 [B, C] from token ids and mask [B, N] (t2mjax.text.sentence_tokenizer).

    The batch is padded to a power of two and the positions to the shortest sentence bucket holding every row's
    tokens (padding positions are masked out of the attention and the mean): new captions and batch sizes inside
    a bucket never recompile. Padding changes a row only by float rounding (~1e-7).
    """
    ids_BN, mask_BN = np.asarray(ids_BN, np.int32), np.asarray(mask_BN, bool)
    batch = ids_BN.shape[0]
    length = buckets.sentence_bucket(int(mask_BN.sum(-1).max(initial=1)), cfg.max_seq_length)
    ids_BN, mask_BN = ids_BN[:, :length], mask_BN[:, :length]  # the tokens sit first: later columns are padding
    pad = ((0, buckets.power_of_two(batch) - batch), (0, length - ids_BN.shape[1]))
    padded_BN = np.pad(ids_BN, pad, constant_values=cfg.pad_id)
    padded_mask_BN = np.pad(mask_BN, pad)
    return _encode(variables, cfg, padded_BN, padded_mask_BN)[:batch]

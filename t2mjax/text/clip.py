"""CLIP text tower (OpenAI ViT-B/32 text encoder) in Flax: token ids [B, N] -> caption features [B, C].

Axis letters: B batch (captions), N token positions (77), D width, H heads, E head width, F MLP width,
C caption feature width (text_projection's output).

OpenAI's `encode_text`: token + positional embedding, a causal pre-LayerNorm transformer with QuickGELU MLPs,
`ln_final`, the hidden state at the end-of-text position (the argmax of the ids: <|endoftext|> has the highest
id) times `text_projection`. The feature is not L2-normalised. Parameter names mirror OpenAI's state dict, so
convert/clip.py reads like a diff against it.
"""

import dataclasses
import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from t2mjax.core import buckets
from t2mjax.core.attention import attend
from t2mjax.core import shapes
from t2mjax.core.config import DictConfig

PRECISIONS = ("default", "high", "highest")


@dataclasses.dataclass(frozen=True)
class CLIPTextConfig(DictConfig):
    """The text tower's sizes; the defaults are OpenAI's ViT-B/32 (38 M text parameters)."""

    vocab_size: int = 49408
    context_length: int = 77
    width: int = 512
    heads: int = 8
    layers: int = 12
    embed_dim: int = 512  # text_projection's output: the caption feature width
    mlp_ratio: int = 4
    layer_norm_eps: float = 1e-5  # torch's LayerNorm default, which CLIP uses
    # fp32 parity with PyTorch needs full-precision matmuls on accelerators that default to TF32/bf16.
    matmul_precision: str = "highest"

    def __post_init__(self):
        for name in ("vocab_size", "context_length", "width", "heads", "layers", "embed_dim", "mlp_ratio"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"CLIPTextConfig.{name}: must be a positive int, got {value!r}")
        if self.width % self.heads:
            raise ValueError(f"CLIPTextConfig.width: {self.width} must be divisible by heads = {self.heads}")
        if not isinstance(self.layer_norm_eps, float) or not 0 < self.layer_norm_eps < 1e-2:
            raise ValueError(f"CLIPTextConfig.layer_norm_eps: must be a float in (0, 0.01), got {self.layer_norm_eps!r}")
        if self.matmul_precision not in PRECISIONS:
            raise ValueError(f"CLIPTextConfig.matmul_precision: must be one of {list(PRECISIONS)}, got "
                             f"{self.matmul_precision!r}")


VIT_B32 = CLIPTextConfig()


def quick_gelu(x):
    """CLIP's GELU approximation x * sigmoid(1.702 x) (not the erf or tanh GELU)."""
    return x * jax.nn.sigmoid(1.702 * x)


def layer_norm(cfg, name):
    # Two-pass variance, as torch computes it: on a residual stream with a large mean or a few huge dims,
    # flax's default E[x^2] - E[x]^2 loses float32 digits.
    return nn.LayerNorm(epsilon=cfg.layer_norm_eps, use_fast_variance=False, name=name)


class MultiheadSelfAttention(nn.Module):
    """torch.nn.MultiheadAttention as CLIP uses it: one fused q/k/v projection (`in_proj`), then `out_proj`."""

    cfg: CLIPTextConfig

    @nn.compact
    def __call__(self, x_BND):
        cfg = self.cfg
        split_heads = lambda y: y.reshape(y.shape[:-1] + (cfg.heads, cfg.width // cfg.heads))  # noqa: E731
        query_BNHE, key_BNHE, value_BNHE = map(split_heads, jnp.split(nn.Dense(3 * cfg.width, name="in_proj")(x_BND), 3, -1))
        out_BNHE = attend(query_BNHE, key_BNHE, value_BNHE, is_causal=True)
        return nn.Dense(cfg.width, name="out_proj")(out_BNHE.reshape(x_BND.shape))


class MLP(nn.Module):
    cfg: CLIPTextConfig

    @nn.compact
    def __call__(self, x_BND):
        hidden_BNF = quick_gelu(nn.Dense(self.cfg.mlp_ratio * self.cfg.width, name="c_fc")(x_BND))
        return nn.Dense(self.cfg.width, name="c_proj")(hidden_BNF)


class ResidualAttentionBlock(nn.Module):
    """Pre-LayerNorm block: x + attn(ln_1(x)), then x + mlp(ln_2(x))."""

    cfg: CLIPTextConfig

    @nn.compact
    def __call__(self, x_BND):
        x_BND = x_BND + MultiheadSelfAttention(self.cfg, name="attn")(layer_norm(self.cfg, "ln_1")(x_BND))
        return x_BND + MLP(self.cfg, name="mlp")(layer_norm(self.cfg, "ln_2")(x_BND))


class Transformer(nn.Module):
    cfg: CLIPTextConfig

    @nn.compact
    def __call__(self, x_BND):
        for index in range(self.cfg.layers):
            x_BND = ResidualAttentionBlock(self.cfg, name=f"resblocks_{index}")(x_BND)
        return x_BND


class CLIPTextTransformer(nn.Module):
    """token ids [B, N] (N <= context_length) -> caption features [B, C], float32."""

    cfg: CLIPTextConfig

    @nn.compact
    def __call__(self, ids_BN):
        cfg = self.cfg
        # Initialisers as OpenAI's initialize_parameters (std 0.02, 0.01, width^-0.5); converted weights replace them.
        x_BND = nn.Embed(cfg.vocab_size, cfg.width, embedding_init=nn.initializers.normal(0.02),
                         name="token_embedding")(ids_BN)
        positional_ND = self.param("positional_embedding", nn.initializers.normal(0.01), (cfg.context_length, cfg.width))
        x_BND = layer_norm(cfg, "ln_final")(Transformer(cfg, name="transformer")(x_BND + positional_ND[:ids_BN.shape[1]]))
        end_B = jnp.argmax(ids_BN, axis=-1)  # <|endoftext|> is the largest id
        pooled_BD = jnp.take_along_axis(x_BND, end_B[:, None, None], axis=1)[:, 0]
        projection_DC = self.param("text_projection", nn.initializers.normal(cfg.width**-0.5), (cfg.width, cfg.embed_dim))
        return pooled_BD @ projection_DC


def init(key, cfg):
    """Random variables {'params': ...} for `cfg`."""
    return CLIPTextTransformer(cfg).init(key, jnp.zeros((1, cfg.context_length), jnp.int32))


def abstract(cfg):
    """ShapeDtypeStructs of `init`'s tree: what converters and loaders validate against."""
    return shapes.init_shapes(init, cfg)


@functools.partial(jax.jit, static_argnums=1)
def _encode(variables, cfg, ids_BN):
    with jax.default_matmul_precision(cfg.matmul_precision):
        return CLIPTextTransformer(cfg).apply(variables, ids_BN).astype(jnp.float32)


def encode_text(variables, cfg, ids_BN: Int[Array, "B N"]) -> Float[Array, "B C"]:
    """Caption features float32 [B, C] from token ids [B, context_length] (t2mjax.text.tokenizer.tokenize).

    The batch is padded to a power of two and the positions cut to the shortest context bucket that holds every
    row's end-of-text token (the attention is causal and the feature is read there, so later positions cannot
    change it): new captions and batch sizes inside a bucket never recompile. Padding changes a row only by
    float rounding (~1e-6).
    """
    ids_BN = np.asarray(ids_BN, np.int32)
    batch = ids_BN.shape[0]
    length = buckets.context_bucket(int(np.max(np.argmax(ids_BN, axis=-1))), cfg.context_length)
    padded_BN = np.pad(ids_BN[:, :length], ((0, buckets.power_of_two(batch) - batch), (0, 0)))
    return _encode(variables, cfg, padded_BN)[:batch]

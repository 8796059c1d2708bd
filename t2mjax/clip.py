"""CLIP text tower (OpenAI ViT-B/32 text encoder) in Flax: token ids [B, N] -> caption features [B, E].

The tower of OpenAI CLIP `encode_text`: token + positional embedding, a causal pre-LayerNorm transformer with
QuickGELU MLPs, `ln_final`, the hidden state at the end-of-text position (the argmax of the ids, since
<|endoftext|> has the highest id) times `text_projection`. The feature is not L2-normalised; the caption
conditioning of the body GPT and the controller uses it as it is.

Parameter names mirror OpenAI's state dict (`token_embedding`, `positional_embedding`,
`transformer.resblocks.N.{ln_1, attn.in_proj, attn.out_proj, ln_2, mlp.c_fc, mlp.c_proj}`, `ln_final`,
`text_projection`), so convert/clip.py reads like a diff against it.

Axes: B batch (captions), N token positions (77), D width, H heads, K head width (D / H), F MLP width,
E output feature width.
"""

import dataclasses
import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.config import DictConfig

_PRECISIONS = {
    "default": jax.lax.Precision.DEFAULT,
    "high": jax.lax.Precision.HIGH,
    "highest": jax.lax.Precision.HIGHEST,
}


@dataclasses.dataclass(frozen=True)
class CLIPTextConfig(DictConfig):
    """The text tower's sizes; the defaults are OpenAI's ViT-B/32 (38 M text parameters)."""

    vocab_size: int = 49408
    context_length: int = 77
    width: int = 512
    heads: int = 8
    layers: int = 12
    embed_dim: int = 512  # width of text_projection's output, the caption feature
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
        if not self.layer_norm_eps > 0:
            raise ValueError(f"CLIPTextConfig.layer_norm_eps: must be > 0, got {self.layer_norm_eps}")
        if self.matmul_precision not in _PRECISIONS:
            raise ValueError(
                f"CLIPTextConfig.matmul_precision: must be one of {sorted(_PRECISIONS)}, got {self.matmul_precision!r}"
            )

    @property
    def precision(self):
        return _PRECISIONS[self.matmul_precision]



VIT_B32 = CLIPTextConfig()
# For tests: the same structure, small enough to build and compare in well under a second.
TINY = CLIPTextConfig(vocab_size=300, context_length=16, width=64, heads=4, layers=2, embed_dim=32)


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
    def __call__(self, x_bnd, mask_nn):
        cfg = self.cfg
        head_width = cfg.width // cfg.heads
        qkv_bnd = nn.Dense(3 * cfg.width, precision=cfg.precision, name="in_proj")(x_bnd)
        q_bnd, k_bnd, v_bnd = jnp.split(qkv_bnd, 3, axis=-1)
        split_heads = lambda t: t.reshape(t.shape[:-1] + (cfg.heads, head_width))
        q_bnhk, k_bnhk, v_bnhk = split_heads(q_bnd), split_heads(k_bnd), split_heads(v_bnd)
        logits_bhnn = jnp.einsum("bnhk,bmhk->bhnm", q_bnhk, k_bnhk, precision=cfg.precision) / np.sqrt(head_width)
        logits_bhnn = jnp.where(mask_nn, logits_bhnn, -jnp.inf)
        weights_bhnn = jax.nn.softmax(logits_bhnn, axis=-1)
        out_bnhk = jnp.einsum("bhnm,bmhk->bnhk", weights_bhnn, v_bnhk, precision=cfg.precision)
        out_bnd = out_bnhk.reshape(out_bnhk.shape[:-2] + (cfg.width,))
        return nn.Dense(cfg.width, precision=cfg.precision, name="out_proj")(out_bnd)


class MLP(nn.Module):
    cfg: CLIPTextConfig

    @nn.compact
    def __call__(self, x_bnd):
        cfg = self.cfg
        h_bnf = quick_gelu(nn.Dense(cfg.mlp_ratio * cfg.width, precision=cfg.precision, name="c_fc")(x_bnd))
        return nn.Dense(cfg.width, precision=cfg.precision, name="c_proj")(h_bnf)


class ResidualAttentionBlock(nn.Module):
    """Pre-LayerNorm block: x + attn(ln_1(x)), then x + mlp(ln_2(x))."""

    cfg: CLIPTextConfig

    @nn.compact
    def __call__(self, x_bnd, mask_nn):
        attention = MultiheadSelfAttention(self.cfg, name="attn")
        x_bnd = x_bnd + attention(layer_norm(self.cfg, "ln_1")(x_bnd), mask_nn)
        return x_bnd + MLP(self.cfg, name="mlp")(layer_norm(self.cfg, "ln_2")(x_bnd))


class Transformer(nn.Module):
    cfg: CLIPTextConfig

    @nn.compact
    def __call__(self, x_bnd, mask_nn):
        for index in range(self.cfg.layers):
            x_bnd = ResidualAttentionBlock(self.cfg, name=f"resblocks_{index}")(x_bnd, mask_nn)
        return x_bnd


class CLIPTextTransformer(nn.Module):
    """token ids [B, N] (N = context_length) -> caption features [B, E], float32."""

    cfg: CLIPTextConfig

    @nn.compact
    def __call__(self, token_ids_bn):
        cfg = self.cfg
        num_tokens = token_ids_bn.shape[-1]
        # Initialisers as OpenAI's initialize_parameters (std 0.02, 0.01, width^-0.5); converted weights replace them.
        embedding = nn.Embed(
            cfg.vocab_size, cfg.width, embedding_init=nn.initializers.normal(0.02), name="token_embedding"
        )
        x_bnd = embedding(token_ids_bn)
        positional_nd = self.param(
            "positional_embedding", nn.initializers.normal(0.01), (cfg.context_length, cfg.width)
        )
        x_bnd = x_bnd + positional_nd[:num_tokens]
        causal_nn = jnp.tril(jnp.ones((num_tokens, num_tokens), dtype=bool))
        x_bnd = Transformer(cfg, name="transformer")(x_bnd, causal_nn)
        x_bnd = layer_norm(cfg, "ln_final")(x_bnd)
        # <|endoftext|> is the largest id, so its position is the argmax (as OpenAI's encode_text takes it).
        eot_b = jnp.argmax(token_ids_bn, axis=-1)
        pooled_bd = jnp.take_along_axis(x_bnd, eot_b[:, None, None], axis=1)[:, 0]
        projection_de = self.param(
            "text_projection", nn.initializers.normal(cfg.width**-0.5), (cfg.width, cfg.embed_dim)
        )
        return jnp.dot(pooled_bd, projection_de, precision=cfg.precision)


@functools.partial(jax.jit, static_argnums=0)
def init_params(cfg, key):
    """Random parameters for `cfg` (tests, and the shapes a converter is checked against)."""
    ids_bn = jnp.zeros((1, cfg.context_length), dtype=jnp.int32)
    return CLIPTextTransformer(cfg).init(key, ids_bn)["params"]


def param_shapes(cfg):
    """jax.eval_shape of the parameters `cfg` implies: the target converters and restores validate against."""
    return jax.eval_shape(init_params, cfg, jax.random.PRNGKey(0))


@functools.partial(jax.jit, static_argnums=1)
def _encode_text_bucket(params, cfg, token_ids_bn):
    return CLIPTextTransformer(cfg).apply({"params": params}, token_ids_bn).astype(jnp.float32)


CONTEXT_BUCKETS = (16, 32)  # shorter token lengths encode_text compiles for, below context_length


def context_bucket(cfg, last_position):
    """The shortest token length (a CONTEXT_BUCKETS entry, else context_length) holding `last_position`."""
    for bucket in CONTEXT_BUCKETS:
        if last_position < bucket < cfg.context_length:
            return bucket
    return cfg.context_length


def batch_bucket(batch_size):
    """The padded batch size `encode_text` compiles for: the next power of two, so few shapes are ever compiled."""
    return 1 << max(0, int(batch_size) - 1).bit_length()


def _check_token_ids(cfg, token_ids):
    if token_ids.ndim != 2 or token_ids.shape[1] != cfg.context_length or token_ids.shape[0] < 1:
        raise ValueError(f"token_ids: expected shape [B >= 1, {cfg.context_length}], got {tuple(token_ids.shape)}")
    if not jnp.issubdtype(token_ids.dtype, jnp.integer):
        raise ValueError(f"token_ids: expected an integer dtype, got {token_ids.dtype}")


def _check_id_range(cfg, values):
    low, high = int(values.min()), int(values.max())
    if low < 0 or high >= cfg.vocab_size:
        raise ValueError(
            f"token_ids: values must lie in [0, vocab_size - 1] = [0, {cfg.vocab_size - 1}], got [{low}, {high}]"
        )


def encode_text(params, cfg, token_ids):
    """Caption features float32 [B, E] from token ids [B, context_length] (e.g. t2mjax.tokenizer.tokenize).

    The batch is zero-padded to `batch_bucket(B)` before the jitted forward and cut back after, so a new
    caption or a batch size in an already seen bucket never recompiles. Rows are independent, so the padding
    changes a row's result only by float rounding (~1e-6: the matmul blocking depends on the batch size).
    Inside a caller's jit the ids are traced and their range cannot be checked; outside it, ids outside the
    vocabulary are an error (an embedding lookup would clamp them silently).
    """
    if not hasattr(token_ids, "shape"):
        token_ids = np.asarray(token_ids)
    _check_token_ids(cfg, token_ids)
    batch = token_ids.shape[0]
    padding = batch_bucket(batch) - batch
    try:
        values_bn = np.asarray(token_ids)
    except jax.errors.TracerArrayConversionError:
        padded_bn = jnp.pad(token_ids.astype(jnp.int32), ((0, padding), (0, 0)))
    else:
        _check_id_range(cfg, values_bn)
        # The attention is causal and the feature is read at <|endoftext|> (the largest id): the positions
        # after every row's EOT cannot change any feature, so cut them to a short bucket (77 -> 16 tokens
        # for a usual caption: about a fifth of the work).
        length = context_bucket(cfg, int(np.max(np.argmax(values_bn, axis=-1))))
        padded_bn = np.pad(values_bn[:, :length].astype(np.int32), ((0, padding), (0, 0)))
    return _encode_text_bucket(params, cfg, padded_bn)[:batch]

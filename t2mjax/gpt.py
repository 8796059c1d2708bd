"""The body GPT: T2M-GPT's Text2Motion_Transformer (T2M_GPT_SPEC.md section 2), with a KV-cache decoder.

Axis letters: B batch, N token ids, S sequence positions (the condition at 0, token i at i + 1), Q positions of
a chunk being decoded, D width (embed_dim), C caption feature width, H heads, E head width, V output classes
(num_vq codes + END).

Ids 0..num_vq-1 are VQ codes, num_vq is END and num_vq + 1 is PAD; the head predicts codes and END only.
Submodules carry the torch attribute names, so convert/gpt.py is a mapping table; each block's query, key and
value are one fused `qkv` projection (one 512 x 1536 kernel streams faster on XLA:CPU than three 512 x 512).
The learned `pos_embedding` of the original is never used in its forward and has no counterpart here.
Sampling is `sample` / `continue_sample` at the end; the loop itself is model-agnostic (t2mjax/nn/sampling.py).
"""

import dataclasses
import functools
import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from t2mjax.nn import kv_cache, sampling
from t2mjax.core.attention import attend
from t2mjax.core import shapes
from t2mjax.core.config import DictConfig

LAYER_NORM_EPS = 1e-5  # torch's default; Flax's is 1e-6
INIT_STD = 0.02  # the original's _init_weights


@dataclasses.dataclass(frozen=True)
class GPTConfig(DictConfig):
    """Sizes of a Text2Motion_Transformer. `num_layers` counts the blocks of ONE half (base or head)."""

    num_vq: int = 512
    embed_dim: int = 512
    clip_dim: int = 512
    block_size: int = 51
    num_layers: int = 4
    n_head: int = 8
    fc_rate: int = 4

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"GPTConfig.{field.name}: must be a positive int, got {value!r}")
        if self.block_size < 3:
            raise ValueError(f"GPTConfig.block_size: must be >= 3 (condition + 2 tokens), got {self.block_size}")
        if self.embed_dim % self.n_head:
            raise ValueError(f"GPTConfig.embed_dim: {self.embed_dim} is not divisible by n_head = {self.n_head}")
        if self.embed_dim % 2:
            raise ValueError(f"GPTConfig.embed_dim: the sin/cos table needs an even width, got {self.embed_dim}")

    @property
    def end_id(self):
        return self.num_vq

    @property
    def pad_id(self):
        return self.num_vq + 1

    @property
    def head_dim(self):
        return self.embed_dim // self.n_head

    @property
    def num_blocks(self):
        return 2 * self.num_layers

    @property
    def max_context(self):
        """Tokens that fit after the condition in one block."""
        return self.block_size - 1


# The published body GPT ("4 layers / 512 d / 8 heads / block 51 / num_vq 512", 4 blocks per half).
SEED_CONFIG = GPTConfig()
# T2M-GPT's released HumanML3D model (9 per half, 1024 d, 16 heads).
RELEASED_T2M_CONFIG = GPTConfig(embed_dim=1024, num_layers=9, n_head=16)


def sinusoid_table(block_size, embed_dim):
    """[S, D] fixed position table: even columns sin(p * w_i), odd columns cos(p * w_i), interleaved."""
    position_S1 = np.arange(block_size, dtype=np.float64)[:, None]
    rate = np.exp(-np.arange(0, embed_dim, 2, dtype=np.float64) * math.log(10000.0) / embed_dim)
    table_SD = np.zeros((block_size, embed_dim), np.float64)
    table_SD[:, 0::2] = np.sin(position_S1 * rate)
    table_SD[:, 1::2] = np.cos(position_S1 * rate)
    return table_SD.astype(np.float32)


def _dense(features, name, use_bias=True):
    return nn.Dense(features, use_bias=use_bias, kernel_init=nn.initializers.normal(INIT_STD), name=name)


def _layer_norm(name):
    return nn.LayerNorm(epsilon=LAYER_NORM_EPS, name=name)


class CausalCrossConditionalSelfAttention(nn.Module):
    """Plain causal self-attention (the "cross condition" is just position 0)."""

    cfg: GPTConfig

    @nn.compact
    def __call__(self, x_BQD, cache=None, layer=0, start=0):
        cfg = self.cfg
        batch, queries, _ = x_BQD.shape
        qkv_BQ3D = _dense(3 * cfg.embed_dim, "qkv")(x_BQD)
        query_BQHE, key_BQHE, value_BQHE = (y.reshape(batch, queries, cfg.n_head, cfg.head_dim)
                                            for y in jnp.split(qkv_BQ3D, 3, axis=-1))
        if cache is None:
            y_BQHE = attend(query_BQHE, key_BQHE, value_BQHE, is_causal=True)
        else:
            cache = kv_cache.write_layer(cache, layer, start, key_BQHE, value_BQHE)
            keys_BSHE, values_BSHE = cache.key[layer], cache.value[layer]
            mask_QS = kv_cache.chunk_mask(start, queries, keys_BSHE.shape[1])
            y_BQHE = attend(query_BQHE, keys_BSHE, values_BSHE, mask=mask_QS[None, None])
        return _dense(cfg.embed_dim, "proj")(y_BQHE.reshape(batch, queries, cfg.embed_dim)), cache


class MLP(nn.Module):
    """torch's Sequential(Linear, GELU, Linear, Dropout): parameters at indices 0 and 2."""

    cfg: GPTConfig

    @nn.compact
    def __call__(self, x_BQD):
        hidden = _dense(self.cfg.fc_rate * self.cfg.embed_dim, "0")(x_BQD)
        return _dense(self.cfg.embed_dim, "2")(nn.gelu(hidden, approximate=False))


class Block(nn.Module):
    """Pre-LN GPT block: x + attn(ln1(x)), then + mlp(ln2(x))."""

    cfg: GPTConfig

    @nn.compact
    def __call__(self, x_BQD, cache=None, layer=0, start=0):
        attended, cache = CausalCrossConditionalSelfAttention(self.cfg, name="attn")(
            _layer_norm("ln1")(x_BQD), cache, layer, start)
        x_BQD = x_BQD + attended
        return x_BQD + MLP(self.cfg, name="mlp")(_layer_norm("ln2")(x_BQD)), cache


class CrossCondTransBase(nn.Module):
    cfg: GPTConfig

    def setup(self):
        cfg = self.cfg
        self.tok_emb = nn.Embed(cfg.num_vq + 2, cfg.embed_dim, embedding_init=nn.initializers.normal(INIT_STD))
        self.cond_emb = _dense(cfg.embed_dim, "cond_emb")
        self.blocks = [Block(cfg) for _ in range(cfg.num_layers)]

    def embed_condition(self, cond_BC):
        return self.cond_emb(cond_BC)[:, None, :]

    def embed_tokens(self, ids_BN):
        return self.tok_emb(ids_BN)

    def __call__(self, x_BQD, cache=None, start=0):
        table_SD = jnp.asarray(sinusoid_table(self.cfg.block_size, self.cfg.embed_dim))
        x_BQD = x_BQD + jax.lax.dynamic_slice_in_dim(table_SD, start, x_BQD.shape[1])[None]
        for index, block in enumerate(self.blocks):
            x_BQD, cache = block(x_BQD, cache, index, start)
        return x_BQD, cache


class CrossCondTransHead(nn.Module):
    cfg: GPTConfig

    def setup(self):
        cfg = self.cfg
        self.blocks = [Block(cfg) for _ in range(cfg.num_layers)]
        self.ln_f = _layer_norm("ln_f")
        self.head = _dense(cfg.num_vq + 1, "head", use_bias=False)

    def __call__(self, x_BQD, cache=None, start=0):
        for index, block in enumerate(self.blocks):
            x_BQD, cache = block(x_BQD, cache, self.cfg.num_layers + index, start)
        return self.head(self.ln_f(x_BQD)), cache


class Text2MotionTransformer(nn.Module):
    cfg: GPTConfig

    def setup(self):
        self.trans_base = CrossCondTransBase(self.cfg)
        self.trans_head = CrossCondTransHead(self.cfg)

    def embed(self, cond_BC, ids_BN):
        """[B, N + 1, D]: the condition at position 0, then the tokens."""
        return jnp.concatenate([self.trans_base.embed_condition(cond_BC), self.trans_base.embed_tokens(ids_BN)], 1)

    def decode(self, x_BQD, cache=None, start=0):
        """Logits [B, Q, V] for embedded positions [start, start + Q); with a cache, reads and writes it."""
        x_BQD, cache = self.trans_base(x_BQD, cache, start)
        return self.trans_head(x_BQD, cache, start)

    def __call__(self, cond_BC, ids_BN):
        return self.decode(self.embed(cond_BC, ids_BN))[0]

    def step(self, token_B, cache, position):
        logits_B1V, cache = self.decode(self.trans_base.embed_tokens(token_B[:, None]), cache, position)
        return logits_B1V[:, 0], cache


def init(key, cfg):
    """Random variables {'params': ...} with the original's init (N(0, 0.02) weights, zero biases, unit norms)."""
    return Text2MotionTransformer(cfg).init(key, jnp.zeros((1, cfg.clip_dim), jnp.float32), jnp.zeros((1, 1), jnp.int32))


def abstract(cfg):
    """ShapeDtypeStructs of `init`'s tree: what converters and loaders validate against."""
    return shapes.init_shapes(init, cfg)


def init_cache(cfg, batch, dtype=jnp.float32):
    return kv_cache.init_cache(cfg.num_blocks, batch, cfg.block_size, cfg.n_head, cfg.head_dim, dtype)


@functools.partial(jax.jit, static_argnames=("cfg",))
def logits(variables, cfg, cond_BC: Float[Array, "B C"], ids_BN: Int[Array, "B N"]) -> Float[Array, "B N+1 V"]:
    """Full causal forward; position i predicts token i (position 0 is the condition). N <= block_size - 1."""
    return Text2MotionTransformer(cfg).apply(variables, cond_BC, ids_BN)


@functools.partial(jax.jit, static_argnames=("cfg",))
def prefill(variables, cfg, cond_BC, ids_BN, cache):
    """Decode the condition and ids at positions 0..N into `cache`: (logits [B, N + 1, V], cache)."""
    model = Text2MotionTransformer(cfg)
    x_BSD = model.apply(variables, cond_BC, ids_BN, method=Text2MotionTransformer.embed)
    return model.apply(variables, x_BSD, cache, 0, method=Text2MotionTransformer.decode)


@functools.partial(jax.jit, static_argnames=("cfg",))
def step(variables, cfg, token_B, cache, position):
    """Decode the token at `position` (>= 1, may be traced) on a cache holding 0..position-1: (logits [B, V], cache)."""
    return Text2MotionTransformer(cfg).apply(variables, token_B, cache, position, method=Text2MotionTransformer.step)


@functools.partial(jax.jit, static_argnames=("cfg", "options"))
def _sample(variables, cfg, options, cond_BC, context_BP, key, limits_B):
    logits_BSV, cache = prefill(variables, cfg, cond_BC, context_BP, init_cache(cfg, cond_BC.shape[0]))

    def step_fn(token_B, cache, position):
        return step(variables, cfg, token_B, cache, position)

    def refill_fn(context_BW, cache):
        # The sliding window: forget the old context, re-decode cond + the last W tokens at 1..W.
        logits_BWV, cache = prefill(variables, cfg, cond_BC, context_BW, cache)
        return logits_BWV[:, -1], cache

    keys_B = sampling.row_keys(key, cond_BC.shape[0])
    output, _ = sampling.sample_loop(step_fn, refill_fn, logits_BSV[:, -1], cache, keys_B, options, context_BP=context_BP,
                                     max_context=cfg.max_context, end_id=cfg.end_id, pad_id=cfg.pad_id,
                                     limits_B=limits_B)
    return output


def sample(variables, cfg, cond_BC, key, options=sampling.SamplerOptions(), limits_B=None):
    """Token ids for each caption feature: SampleOutput(ids [B, max_tokens] PAD-padded, lengths [B]).

    `key` is one PRNG key (row b draws with fold_in(key, b)) or one key per row, [B] (a row's tokens then depend
    on its own key and inputs only, not on its position or its batch mates). One jitted while_loop; past one block the sliding window of `options.window` (< block_size - 1) tokens
    continues it. END ends a row unless `options.min_tokens` still forbids it. limits_B [B] (optional, may be
    traced) stops row b after limits_B[b] tokens without changing the compiled shape.
    """
    context_BP = jnp.zeros((cond_BC.shape[0], 0), jnp.int32)
    return _sample(variables, cfg, options, cond_BC, context_BP, key, limits_B)


def continue_sample(variables, cfg, cond_BC, prefix_BP, keep, key, options=sampling.SamplerOptions(), limits_B=None):
    """Cap-and-reinfer: continue the code ids `prefix_BP` under a (new) caption feature `cond_BC`.

    The last `keep` prefix tokens (<= block_size - 1) are the context, at positions 1..keep after the condition.
    Returns the continuation alone, SampleOutput(ids [B, max_tokens], lengths [B]); limits_B as in `sample`.
    """
    context_BP = jnp.asarray(prefix_BP)[:, prefix_BP.shape[1] - keep:].astype(jnp.int32)
    return _sample(variables, cfg, options, cond_BC, context_BP, key, limits_B)

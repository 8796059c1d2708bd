"""The body GPT: T2M-GPT's Text2Motion_Transformer (T2M_GPT_SPEC.md section 2), with a KV-cache decoder.

Axes: B batch, N token ids, S sequence positions (condition at 0, token i at i + 1), Q positions of a
chunk being decoded, D width (embed_dim), C clip feature width, H heads, E head width, V output classes
(num_vq codes + END).

Ids 0..num_vq-1 are VQ codes, num_vq is END and num_vq + 1 is PAD; the head predicts codes and END only.
The model is `trans_base` (condition + token embeddings, fixed interleaved sinusoid, num_layers blocks)
followed by `trans_head` (another num_layers blocks, ln_f, a bias-free head). Submodules carry the torch
attribute names, so convert/gpt.py is a plain mapping table, except that each block's query, key and value
are one fused `qkv` projection (see CausalCrossConditionalSelfAttention). The learned `pos_embedding` of the original
is never used in its forward and has no counterpart here.

Sampling (plain multinomial by default, sliding-window continuation, cap-and-reinfer) is `sample` and
`continue_sample` at the end of this file; the loop itself is model-agnostic, in t2mjax/sampling.py.
"""

import dataclasses
import functools
import json
import math
import os

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from t2mjax import checkpoint, kv_cache, sampling
from t2mjax.config import DictConfig

FRAMES_PER_TOKEN = 4  # the VQ-VAE's temporal downsampling (stride 2, down_t 2)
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
            raise ValueError(
                f"GPTConfig.embed_dim: {self.embed_dim} is not divisible by n_head = {self.n_head}"
            )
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


def tiny_config(**overrides):
    """The small config the tests use; keyword overrides change single fields."""
    values = dict(num_vq=16, embed_dim=32, clip_dim=24, block_size=12, num_layers=2, n_head=4, fc_rate=2)
    values.update(overrides)
    return GPTConfig(**values)


def tokens_for_frames(frames):
    """Tokens needed to cover `frames` frames (rounded up to whole tokens)."""
    if not isinstance(frames, (int, np.integer)) or frames < 1:
        raise ValueError(f"frames: must be a positive int, got {frames!r}")
    return -(-int(frames) // FRAMES_PER_TOKEN)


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
    """Plain causal self-attention (the "cross condition" is just position 0).

    The original's separate query, key and value Linears are one `qkv` projection here (columns q, k, v;
    convert/gpt.py concatenates them): at batch 1 a decode step is a chain of matrix-vector products, and
    XLA:CPU streams one 512 x 1536 kernel faster than three 512 x 512 ones (about 0.7 ms of a 6 ms step).
    """

    cfg: GPTConfig

    @nn.compact
    def __call__(self, x_BQD, cache=None, layer=0, start=0):
        cfg = self.cfg
        batch, queries, _ = x_BQD.shape

        def split_heads(y_BQD):
            return y_BQD.reshape(batch, queries, cfg.n_head, cfg.head_dim).transpose(0, 2, 1, 3)

        qkv_BQ3D = _dense(3 * cfg.embed_dim, "qkv")(x_BQD)
        query_BHQE, key_BHQE, value_BHQE = (split_heads(y) for y in jnp.split(qkv_BQ3D, 3, axis=-1))
        if cache is None:
            keys_BHSE, values_BHSE = key_BHQE, value_BHQE
            mask_QS = jnp.tril(jnp.ones((queries, queries), bool))
        else:
            cache = kv_cache.write_layer(cache, layer, start, key_BHQE, value_BHQE)
            keys_BHSE, values_BHSE = cache.key[layer], cache.value[layer]
            mask_QS = kv_cache.chunk_mask(start, queries, keys_BHSE.shape[2])
        scores_BHQS = jnp.einsum("bhqe,bhse->bhqs", query_BHQE, keys_BHSE) / math.sqrt(cfg.head_dim)
        scores_BHQS = jnp.where(mask_QS, scores_BHQS, -jnp.inf)
        weights_BHQS = jax.nn.softmax(scores_BHQS, axis=-1)
        y_BHQE = jnp.einsum("bhqs,bhse->bhqe", weights_BHQS, values_BHSE)
        y_BQD = y_BHQE.transpose(0, 2, 1, 3).reshape(batch, queries, cfg.embed_dim)
        return _dense(cfg.embed_dim, "proj")(y_BQD), cache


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
            _layer_norm("ln1")(x_BQD), cache, layer, start
        )
        x_BQD = x_BQD + attended
        x_BQD = x_BQD + MLP(self.cfg, name="mlp")(_layer_norm("ln2")(x_BQD))
        return x_BQD, cache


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

    def step(self, token_B, cond_BC, cache, position):
        x_B1D = self.trans_base.embed_tokens(token_B[:, None])
        if cond_BC is not None:
            # Position 0 is the condition, not a token; a where keeps `position` traceable.
            x_B1D = jnp.where(position == 0, self.trans_base.embed_condition(cond_BC), x_B1D)
        logits_B1V, cache = self.decode(x_B1D, cache, position)
        return logits_B1V[:, 0], cache


# ---------------------------------------------------------------------------------------------------------
# Pure functions over the parameter pytree.


def init_params(cfg, key):
    """Random parameters with the original's init (N(0, 0.02) weights, zero biases, unit LayerNorms)."""
    cond = jnp.zeros((1, cfg.clip_dim), jnp.float32)
    ids = jnp.zeros((1, 1), jnp.int32)
    return Text2MotionTransformer(cfg).init(key, cond, ids)["params"]


def param_shapes(cfg):
    """jax.eval_shape of init_params: the tree a converted checkpoint must match."""
    return jax.eval_shape(functools.partial(init_params, cfg), jax.random.key(0))


def init_cache(cfg, batch, dtype=jnp.float32):
    """Empty cache [num_blocks, batch, n_head, block_size, head_dim] for keys and values."""
    return kv_cache.init_cache(cfg.num_blocks, batch, cfg.n_head, cfg.block_size, cfg.head_dim, dtype)


def _is_concrete(array):
    return not isinstance(array, jax.core.Tracer)


def check_condition(cfg, cond, what="cond"):
    if cond.ndim != 2 or cond.shape[1] != cfg.clip_dim or cond.shape[0] < 1:
        raise ValueError(f"{what}: expected shape [B, clip_dim] = [B, {cfg.clip_dim}] with B >= 1, got {tuple(cond.shape)}")
    if _is_concrete(cond) and not np.all(np.isfinite(np.asarray(cond))):
        raise ValueError(f"{what}: contains NaN or inf")


def check_ids(cfg, ids, batch, highest, what="ids", max_len=None):
    """ids must be an integer [batch, N] array with values in [0, highest] (and N <= max_len)."""
    if ids.ndim != 2 or ids.shape[0] != batch:
        raise ValueError(f"{what}: expected shape [B, N] with B = {batch}, got {tuple(ids.shape)}")
    if not jnp.issubdtype(ids.dtype, jnp.integer):
        raise ValueError(f"{what}: expected an integer dtype, got {ids.dtype}")
    if max_len is not None and ids.shape[1] > max_len:
        raise ValueError(f"{what}: {ids.shape[1]} tokens do not fit; at most {max_len} (block_size - 1)")
    if _is_concrete(ids) and ids.size:
        values = np.asarray(ids)
        low, high = int(values.min()), int(values.max())
        if low < 0 or high > highest:
            raise ValueError(f"{what}: values must be in [0, {highest}], got min {low}, max {high}")


@functools.partial(jax.jit, static_argnames=("cfg",))
def _logits(params, cfg, cond_BC, ids_BN):
    return Text2MotionTransformer(cfg).apply({"params": params}, cond_BC, ids_BN)


def logits(params, cfg, cond_BC, ids_BN):
    """Full causal forward: [B, N + 1, V]; position i predicts token i (position 0 is the condition).

    ids may include END and PAD (as in training inputs); at most block_size - 1 of them.
    """
    cond_BC, ids_BN = jnp.asarray(cond_BC, jnp.float32), jnp.asarray(ids_BN)
    check_condition(cfg, cond_BC)
    check_ids(cfg, ids_BN, cond_BC.shape[0], cfg.pad_id, max_len=cfg.max_context)
    return _logits(params, cfg, cond_BC, ids_BN)


@functools.partial(jax.jit, static_argnames=("cfg",))
def prefill(params, cfg, cond_BC, ids_BN, cache):
    """Decode the condition and ids at positions 0..N into `cache`: (logits [B, N + 1, V], cache)."""
    model = Text2MotionTransformer(cfg)
    x_BSD = model.apply({"params": params}, cond_BC, ids_BN, method=Text2MotionTransformer.embed)
    return model.apply({"params": params}, x_BSD, cache, 0, method=Text2MotionTransformer.decode)


@functools.partial(jax.jit, static_argnames=("cfg",))
def step(params, cfg, token_B, cache, position, cond_BC=None):
    """Decode one position: (logits [B, V], cache). Position 0 reads `cond_BC`, later ones `token_B`.

    `position` may be traced (inside a loop); the cache must already hold positions 0..position-1.
    Without `cond_BC` the input is always the token (what the sampler uses: position 0 is its prefill).
    """
    return Text2MotionTransformer(cfg).apply(
        {"params": params}, token_B, cond_BC, cache, position, method=Text2MotionTransformer.step
    )


# ---------------------------------------------------------------------------------------------------------
# Sampling: the model bound into sampling.sample_loop.


@functools.partial(jax.jit, static_argnames=("cfg", "options"))
def _sample(params, cfg, options, cond_BC, context_BP, key, limits_B):
    batch = cond_BC.shape[0]
    logits_BSV, cache = prefill(params, cfg, cond_BC, context_BP, init_cache(cfg, batch))

    def step_fn(token_B, cache, position):
        return step(params, cfg, token_B, cache, position)

    def refill_fn(context_BW, cache):
        # The sliding window: forget the old context, re-decode cond + the last W tokens at 1..W.
        logits_BWV, cache = prefill(params, cfg, cond_BC, context_BW, cache)
        return logits_BWV[:, -1], cache

    output, _ = sampling.sample_loop(
        step_fn, refill_fn, logits_BSV[:, -1], cache, key, options,
        context_BP=context_BP, max_context=cfg.max_context, end_id=cfg.end_id, pad_id=cfg.pad_id, limits_B=limits_B,
    )
    return output


def _check_options(cfg, options):
    if not isinstance(options, sampling.SamplerOptions):
        raise ValueError(f"options: expected a SamplerOptions, got {type(options).__name__}")
    if options.window > cfg.max_context - 1:
        raise ValueError(
            f"options.window: {options.window} must be in [1, block_size - 2] = [1, {cfg.max_context - 1}] "
            f"(block_size = {cfg.block_size}; the window plus the next token must fit in one block)"
        )
    if options.top_k is not None and options.top_k > cfg.num_vq + 1:
        raise ValueError(f"options.top_k: {options.top_k} exceeds the {cfg.num_vq + 1} output classes")


def _check_limits(options, cond_BC, limits_B):
    if limits_B is None:
        return None
    limits_B = jnp.asarray(limits_B)
    if limits_B.shape != (cond_BC.shape[0],) or not jnp.issubdtype(limits_B.dtype, jnp.integer):
        raise ValueError(f"limits_B: expected integers of shape [B] = [{cond_BC.shape[0]}], got {limits_B.dtype} "
                         f"{tuple(limits_B.shape)}")
    if _is_concrete(limits_B) and limits_B.size:
        low, high = int(np.min(limits_B)), int(np.max(limits_B))
        if low < 0 or high > options.max_tokens:
            raise ValueError(f"limits_B: each must be in [0, options.max_tokens] = [0, {options.max_tokens}], "
                             f"got range [{low}, {high}]")
    return limits_B.astype(jnp.int32)


def sample(params, cfg, cond_BC, key, options=sampling.SamplerOptions(), limits_B=None):
    """Sample token ids for each caption feature: SampleOutput(ids [B, max_tokens] PAD-padded, lengths [B]).

    One jitted while_loop; past one block the sliding window of `options.window` tokens continues it, so
    any `options.max_tokens` is one call. END ends a row in every window unless `options.min_tokens`
    still forbids it: pass min_tokens = max_tokens for a motion of exactly that length. limits_B [B]
    (optional, may be traced) stops row b after limits_B[b] tokens: the loop runs only as long as the
    longest row needs, and the buffer size (max_tokens, the compiled shape) stays the same.
    """
    cond_BC = jnp.asarray(cond_BC, jnp.float32)
    check_condition(cfg, cond_BC)
    _check_options(cfg, options)
    context_BP = jnp.zeros((cond_BC.shape[0], 0), jnp.int32)
    return _sample(params, cfg, options, cond_BC, context_BP, key, _check_limits(options, cond_BC, limits_B))


def continue_sample(params, cfg, cond_BC, prefix_BP, keep, key, options=sampling.SamplerOptions(), limits_B=None):
    """Cap-and-reinfer: continue the tokens `prefix_BP` under a (new) caption feature `cond_BC`.

    Only the last `keep` prefix tokens are context (decoded at positions 1..keep after the new
    condition). Returns the continuation alone, SampleOutput(ids [B, max_tokens], lengths [B]); the caller
    appends it to whatever part of the prefix it keeps. limits_B as in `sample`.
    """
    cond_BC = jnp.asarray(cond_BC, jnp.float32)
    prefix_BP = jnp.asarray(prefix_BP)
    check_condition(cfg, cond_BC)
    check_ids(cfg, prefix_BP, cond_BC.shape[0], cfg.num_vq - 1, what="prefix")
    _check_options(cfg, options)
    if not isinstance(keep, (int, np.integer)) or not 0 <= keep <= min(prefix_BP.shape[1], cfg.max_context):
        raise ValueError(
            f"keep: {keep!r} must be an int in [0, min(prefix length, block_size - 1)] = "
            f"[0, {min(prefix_BP.shape[1], cfg.max_context)}]"
        )
    context_BP = prefix_BP[:, prefix_BP.shape[1] - keep:].astype(jnp.int32)
    return _sample(params, cfg, options, cond_BC, context_BP, key, _check_limits(options, cond_BC, limits_B))


def load(directory):
    """(params, GPTConfig) from a directory written by convert/gpt.py (params/ orbax tree + config.json)."""
    with open(os.path.join(directory, "config.json")) as handle:
        cfg = GPTConfig.from_dict(json.load(handle)["config"])
    return checkpoint.restore_tree(os.path.join(directory, "params"), param_shapes(cfg), directory), cfg

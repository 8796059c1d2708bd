"""The engine's pieces as ONNX graphs (jax2onnx), weights inside, batch 1: the controller rollout, the body GPT
(prefills and one sampling step with its KV cache explicit), the draw, the VQ decode and the recompose.

Axis letters: B batch (1), T frames (the frame bucket), K waypoints, N tokens, F body frames (4 N), V
vocabulary, S cache slots, H heads, E head width, L cache layers. docs/EXPORT.md lists every graph's inputs and
outputs; examples/onnx_generate.py is the host loop that runs them.
"""

import contextlib
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax import gpt
from t2mjax.nn import kv_cache
from t2mjax.geometry import motion
from t2mjax.runtime import pipeline
from t2mjax.export import draw as draw_lib
from t2mjax.export.stablehlo import frame_buckets, waypoint_buckets

FORMAT = "t2mjax-onnx-1"
OPSET = 23


def _struct(shape, dtype):
    return jax.ShapeDtypeStruct(tuple(shape), dtype)


def _cache_names(cfg, prefix):
    return [f"{prefix}_{kind}_{layer}" for kind in ("key", "value") for layer in range(cfg.num_blocks)]


def _cache_structs(cfg):
    return [_struct((1, cfg.block_size, cfg.n_head, cfg.head_dim), np.float32)] * (2 * cfg.num_blocks)


def _cache_of(cfg, leaves):
    return kv_cache.KVCache(tuple(leaves[:cfg.num_blocks]), tuple(leaves[cfg.num_blocks:]))


def _flat(cache):
    return tuple(cache.key) + tuple(cache.value)


def graphs(engine, frames=None, waypoints=None):
    """{name: (function, [(input name, ShapeDtypeStruct)], [output names])} for the bucket lists given."""
    weights, cfg = engine.weights, engine.configs["gpt"]
    out = {}

    def start(cond_BC):
        logits_BSV, cache = gpt.prefill(weights.gpt, cfg, cond_BC, jnp.zeros((1, 0), jnp.int32), gpt.init_cache(cfg, 1))
        return (logits_BSV[:, -1],) + _flat(cache)

    def context(cond_BC, context_BP):
        logits_BSV, cache = gpt.prefill(weights.gpt, cfg, cond_BC, context_BP, gpt.init_cache(cfg, 1))
        return (logits_BSV[:, -1],) + _flat(cache)

    def step(token_B, position, *cache_leaves):
        logits_BV, cache = gpt.step(weights.gpt, cfg, token_B, _cache_of(cfg, cache_leaves), position)
        return (logits_BV,) + _flat(cache)

    cond = [("cond", _struct((1, engine.captions.width), np.float32))]
    cache_out = _cache_names(cfg, "cache")
    out["gpt_start"] = (start, cond, ["logits"] + cache_out)
    out["gpt_step"] = (step, [("token", _struct((1,), np.int32)), ("position", _struct((), np.int32))]
                       + list(zip(_cache_names(cfg, "past"), _cache_structs(cfg))), ["logits"] + cache_out)
    specs = {T: engine.spec(T) for T in frame_buckets(engine, frames)}
    for length in sorted({spec.window for spec in specs.values()} | {spec.keep for spec in specs.values()}):
        out[f"gpt_context_{length}"] = (context, cond + [("context", _struct((1, length), np.int32))],
                                        ["logits"] + cache_out)
    options = next(iter(specs.values())).options(1, 1)

    def draw(logits_BV, keys_B2, round_index, num_tokens, min_tokens):
        return draw_lib.draw(logits_BV, keys_B2, round_index, num_tokens, min_tokens, options, cfg.end_id)

    vocabulary = jax.eval_shape(start, cond[0][1])[0].shape[-1]
    out["draw"] = (draw, [("logits", _struct((1, vocabulary), np.float32)), ("keys", _struct((1, 2), np.uint32)),
                          ("round", _struct((), np.int32)), ("num_tokens", _struct((), np.int32)),
                          ("min_tokens", _struct((), np.int32))], ["token"])
    controller_width = (engine.configs["controller"].caption_dim if engine._own_controller_features
                        else engine.captions.width)
    for T, spec in specs.items():
        for K in waypoint_buckets(engine, waypoints):
            out[f"controller_T{T}_K{K}"] = _controller(spec, weights, controller_width, K)
        for N in sorted({spec.first_tokens, spec.max_tokens}):
            out[f"decode_T{T}_N{N}"] = _decode(spec, weights, N)
            out[f"recompose_T{T}_F{N * spec.vq.frames_per_token}"] = _recompose(spec, N * spec.vq.frames_per_token)
    return out


def _controller(spec, weights, width, K):
    def controller(caption_BC, waypoints_BK3, mask_BK, T_B):
        request = pipeline.Request(caption=caption_BC, waypoints=waypoints_BK3, mask=mask_BK, T=T_B, keys=None)
        return pipeline.controller_paths(spec, weights, request)

    return controller, [("caption", _struct((1, width), np.float32)), ("waypoints", _struct((1, K, 3), np.float32)),
                        ("mask", _struct((1, K), np.bool_)), ("T", _struct((1,), np.int32))], ["P", "head", "delta"]


def _decode(spec, weights, N):
    def decode(ids_BN, lengths_B):
        return pipeline.decode_body(spec, weights, ids_BN, lengths_B)

    return decode, [("ids", _struct((1, N), np.int32)), ("lengths", _struct((1,), np.int32))], ["body", "frames"]


def _recompose(spec, F):
    def recompose(body_BF_, frames_B, P_BT2, head_BT, delta_BT, T_B):
        features_BT_, valid_B, tau_BT = pipeline.place_on_path(spec, body_BF_, frames_B, P_BT2, head_BT, delta_BT,
                                                               T_B, jnp.zeros((1,), jnp.float32))
        return features_BT_, motion.features_to_joints(features_BT_), valid_B, tau_BT

    T = spec.frames
    return recompose, [("body", _struct((1, F, motion.NUM_FEATURES), np.float32)), ("frames", _struct((1,), np.int32)),
                       ("P", _struct((1, T, 2), np.float32)), ("head", _struct((1, T), np.float32)),
                       ("delta", _struct((1, T), np.float32)), ("T", _struct((1,), np.int32))], \
        ["features", "joints", "valid_len", "tau"]


def _searchsorted_by_counting(sorted_F, queries, side="left", sorter=None, method=None):
    """jnp.searchsorted as a count of knots below (side "left") or at or below ("right") each query: the same
    integers, as comparisons and a sum that ONNX holds (the default method's scan has a gather jax2onnx cannot
    convert, and "compare_all" a total-order primitive it has no rule for)."""
    if sorter is not None:
        raise ValueError("sorter: not supported in an exported graph")
    queries = jnp.asarray(queries)
    flat = queries.reshape(-1)[:, None]
    below = (sorted_F[None, :] <= flat) if side == "right" else (sorted_F[None, :] < flat)
    return jnp.sum(below, axis=1, dtype=jnp.int32).reshape(queries.shape)


CUMSUM_BLOCK = 16  # XLA:CPU rewrites a cumulative sum as prefix sums over blocks of 16, then over the blocks


def _sequential_sum(x):
    running = [x[..., 0]]
    for index in range(1, x.shape[-1]):
        running.append(running[-1] + x[..., index])
    return jnp.stack(running, axis=-1)


def _blocked_cumsum(x):
    """Prefix sums along the last axis in XLA:CPU's order (in-block running sums plus the earlier blocks'
    total), so that onnxruntime adds the same floats in the same order as the engine."""
    length = x.shape[-1]
    if length <= CUMSUM_BLOCK:
        return _sequential_sum(x)
    pad = -length % CUMSUM_BLOCK
    padded = jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, pad)])
    within = _sequential_sum(padded.reshape(padded.shape[:-1] + (-1, CUMSUM_BLOCK)))
    before = _blocked_cumsum(within[..., -1])
    before = jnp.concatenate([jnp.zeros_like(before[..., :1]), before[..., :-1]], axis=-1)
    return (before[..., None] + within).reshape(padded.shape)[..., :length]


def _cumsum_like_xla(a, axis=None, dtype=None, out=None):
    if out is not None or axis is None:
        raise ValueError("cumsum: an exported graph takes an explicit axis and no out")
    a = jnp.asarray(a, dtype)
    return jnp.moveaxis(_blocked_cumsum(jnp.moveaxis(a, axis, -1)), -1, axis)


@contextlib.contextmanager
def _traceable_for_onnx():
    """While tracing: jnp.searchsorted by counting (the A-warp's search) and jnp.cumsum in XLA:CPU's order (the
    arc lengths, the root's integration); the arc length of a 200-frame path is ~30 m, so another summation
    order moves tau by ~1e-4 frames where the body steps ~1 cm a frame."""
    originals = jnp.searchsorted, jnp.cumsum
    jnp.searchsorted, jnp.cumsum = _searchsorted_by_counting, _cumsum_like_xla
    try:
        yield
    finally:
        jnp.searchsorted, jnp.cumsum = originals


def convert(function, inputs, outputs, name):
    """One graph through jax2onnx: a ModelProto whose inputs and outputs carry the names given."""
    from jax2onnx import to_onnx

    # Traced here, before jax2onnx patches flax and jnp with primitives of its own (which fail under jit, vmap and
    # the sampler's loops); it then converts the plain jaxpr's primitives.
    structs = [struct for _, struct in inputs]
    with _traceable_for_onnx():
        closed = jax.make_jaxpr(function)(*structs)

    def plain(*args):
        return tuple(jax.core.eval_jaxpr(closed.jaxpr, closed.consts, *args))

    return to_onnx(plain, structs, model_name=name, opset=OPSET, input_names=[n for n, _ in inputs],
                   output_names=outputs)


def export_onnx(engine, out_dir, frames=None, waypoints=None, log=print, only=None):
    """Write <graph>.onnx files and manifest.json (the host loop's constants) into out_dir."""
    import onnx

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, (function, inputs, outputs) in graphs(engine, frames, waypoints).items():
        if only is not None and name not in only:
            continue
        onnx.save(convert(function, inputs, outputs, name), str(out / f"{name}.onnx"))
        written[name] = {"inputs": {n: [list(s.shape), str(s.dtype)] for n, s in inputs}, "outputs": outputs}
        log(f"onnx: {name}.onnx")
    cfg = engine.configs["gpt"]
    specs = {T: engine.spec(T) for T in frame_buckets(engine, frames)}
    manifest = {"format": FORMAT, "opset": OPSET, "follow_up_rounds": pipeline.FOLLOW_UP_ROUNDS,
                "frames_per_token": engine.frames_per_token, "end_id": cfg.end_id, "pad_id": cfg.pad_id,
                "max_context": cfg.max_context, "cache_layers": cfg.num_blocks,
                "buckets": {str(T): {"first_tokens": s.first_tokens, "max_tokens": s.max_tokens, "window": s.window,
                                     "keep": s.keep} for T, s in specs.items()},
                "waypoint_buckets": waypoint_buckets(engine, waypoints), "graphs": written}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest

"""Generate a clip with the exported ONNX graphs, onnxruntime and numpy alone (docs/EXPORT.md).

    python examples/onnx_generate.py EXPORT_DIR REQUEST.npz OUT.npz

REQUEST.npz: a request file of `t2mjax export` (caption features, padded waypoints, mask, T, keys; batch 1).
OUT.npz: features [T, 369], joints [T, J, 3], valid_len, P, head, delta, tau, tokens, follow_up_rounds: the
engine's generate for that request, before the foot cleanup (generate(..., cleanup=False)). The host loop below
is the engine's: the controller's path, the body GPT sampled token by token (the KV cache goes in and out of gpt_step; the draw graph picks each token with the
engine's keys), the VQ decode and the recompose, then up to follow_up_rounds cap-and-reinfer rounds.
"""

import json
import pathlib
import sys

import numpy as np
import onnxruntime


class Graphs:
    """The exported graphs of one directory, each run with named inputs and outputs."""

    def __init__(self, export_dir):
        self.dir = pathlib.Path(export_dir)
        self.manifest = json.loads((self.dir / "manifest.json").read_text())
        self.sessions = {}

    def __call__(self, name, **inputs):
        if name not in self.sessions:
            self.sessions[name] = onnxruntime.InferenceSession(str(self.dir / f"{name}.onnx"),
                                                               providers=["CPUExecutionProvider"])
        outputs = self.manifest["graphs"][name]["outputs"]
        return dict(zip(outputs, self.sessions[name].run(outputs, inputs)))


def _scalar(value):
    return np.asarray(value, np.int32)  # a 0-d array: onnxruntime takes arrays only


def _cache(result):
    return {name.replace("cache_", "past_", 1): value for name, value in result.items() if name.startswith("cache_")}


def sample_round(graphs, cond, context, keys, round_index, limit, min_tokens, window):
    """One round of the sampler: `limit` tokens (fewer if END comes) after the context tokens (may be none)."""
    m = graphs.manifest
    if limit <= 0:
        return []
    if context:
        out = graphs(f"gpt_context_{len(context)}", cond=cond, context=np.asarray([context], np.int32))
    else:
        out = graphs("gpt_start", cond=cond)
    history, tokens, context_len = list(context), [], len(context)
    while True:
        token = int(graphs("draw", logits=out["logits"], keys=keys, round=_scalar(round_index),
                           num_tokens=_scalar(len(tokens)), min_tokens=_scalar(min_tokens))["token"][0])
        if token == m["end_id"]:
            return tokens
        tokens.append(token)
        if len(tokens) >= limit:
            return tokens
        if context_len < m["max_context"]:  # the next position fits in the block: one step on the cache
            context_len += 1
            out = graphs("gpt_step", token=np.asarray([token], np.int32), position=_scalar(context_len),
                         **_cache(out))
        else:  # the sliding window: the condition and the last `window` tokens, decoded afresh
            recent = (history + tokens)[-window:]
            out = graphs(f"gpt_context_{window}", cond=cond, context=np.asarray([recent], np.int32))
            context_len = window


def place(graphs, frames, ids, tokens, paths, T_B):
    """Decode the first `tokens` ids of a buffer of len(ids), then the recompose on the controller's path."""
    per_token = graphs.manifest["frames_per_token"]
    decoded = graphs(f"decode_T{frames}_N{len(ids)}", ids=np.asarray([ids], np.int32),
                     lengths=np.asarray([tokens], np.int32))
    return graphs(f"recompose_T{frames}_F{per_token * len(ids)}", body=decoded["body"], frames=decoded["frames"],
                  T=T_B, **paths)


def generate(export_dir, request, graphs=None):
    """The clip's arrays (see the module docstring); `graphs` reuses the sessions of an earlier call."""
    graphs = Graphs(export_dir) if graphs is None else graphs
    m = graphs.manifest
    frames = int(request["frames"])
    bucket, count = m["buckets"].get(str(frames)), request["waypoints"].shape[1]
    if bucket is None or f"controller_T{frames}_K{count}" not in m["graphs"]:
        raise SystemExit(f"request: no exported graphs for {frames} frames and {count} waypoints")
    T_B, keys, cond = request["T"].astype(np.int32), request["keys"].astype(np.uint32), request["caption"]
    T, per_token = int(T_B[0]), m["frames_per_token"]
    paths = graphs(f"controller_T{frames}_K{count}", caption=request.get("controller_caption", cond),
                   waypoints=request["waypoints"], mask=request["mask"], T=T_B)
    limit = -(-T // per_token)
    tokens = sample_round(graphs, cond, [], keys, 0, limit, bucket["first_tokens"], bucket["window"])
    ids = tokens + [m["pad_id"]] * (bucket["first_tokens"] - len(tokens))
    out, rounds = place(graphs, frames, ids, len(tokens), paths, T_B), 0
    for round_index in range(1, m["follow_up_rounds"] + 1):
        if int(out["valid_len"][0]) >= T:
            break
        rounds += 1
        context = tokens[len(tokens) - bucket["keep"]:]
        tokens = tokens + sample_round(graphs, cond, context, keys, round_index, limit, bucket["first_tokens"],
                                       bucket["window"])
        ids = tokens + [m["pad_id"]] * (bucket["max_tokens"] - len(tokens))
        out = place(graphs, frames, ids, len(tokens), paths, T_B)
    return {"features": out["features"][0, :T], "joints": out["joints"][0, :T], "valid_len": out["valid_len"][0],
            "P": paths["P"][0, :T], "head": paths["head"][0, :T], "delta": paths["delta"][0, :T],
            "tau": out["tau"][0, :T], "tokens": np.asarray(tokens, np.int32), "follow_up_rounds": np.int32(rounds)}


def main(argv):
    if len(argv) != 3:
        raise SystemExit(__doc__)
    with np.load(argv[1]) as stored:
        request = dict(stored)
    np.savez(argv[2], **generate(argv[0], request))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The Engine: a loaded bundle that turns captions + waypoints into [T, 369] motion (the model card's API).

    engine = Engine.load("bundle/")
    clips = engine.generate(captions, constraint_lists, T, key)   # one jitted first pass per batch
    longer = engine.continue_clip(clips[0], 120, "a person jogs", constraints, T=300, key=key)
    features, valid_len = engine.feats369(caption, constraints, T=200, key=key)
    features, frames = engine.free369(caption, key)

The Engine validates requests (t2mjax/runtime/requests.py), pads them to buckets, shards the batch over the devices
(t2mjax/core/sharding.py) and calls the jitted passes of t2mjax/runtime/pipeline.py; files are t2mjax/runtime/outputs.py's job.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.core import buckets
from t2mjax.text import caption_features
from t2mjax.geometry import cleanup, motion
from t2mjax.runtime import continuation, pipeline, requests
from t2mjax import vq
from t2mjax.geometry import cleanup as cleanup_io
from t2mjax.runtime import objectives as objectives_io
from t2mjax.runtime import refine as refine_io
from t2mjax.runtime import refine_clips
from t2mjax.persistence import bundle as bundle_io
from t2mjax.runtime import streaming
from t2mjax.text.captions import CaptionEncoder, SentenceEncoder, features_of
from t2mjax.runtime.results import Clip
from t2mjax.core.sharding import BatchSharding
from t2mjax.text.text_table import TableEncoder

COMPONENTS = ("vq", "gpt", "controller")


@functools.partial(jax.jit, static_argnames=("fps",))
def _cleaned(features_BT_, valid_len_B, fps):
    """t2mjax.geometry.cleanup on a pass's output (frames from valid_len on stay held): (features, joints, report)."""
    features_BT_, report = cleanup.cleanup(features_BT_, valid_len=valid_len_B, fps=fps)
    return features_BT_, motion.features_to_joints(features_BT_), report
TEXT_COMPONENTS = bundle_io.TEXT_COMPONENTS  # one of them: CLIP's text tower, a table of training captions, MiniLM


class Engine:
    """A bundle ready to generate. Build with Engine.load(bundle_dir)."""

    def __init__(self, loaded, devices=None):
        missing = [name for name in COMPONENTS if name not in loaded.components]
        text = [name for name in TEXT_COMPONENTS if name in loaded.components]
        if missing or not text:
            missing += [] if text else [" or ".join(TEXT_COMPONENTS)]
            raise ValueError(f"bundle {loaded.path}: components: the engine needs {list(COMPONENTS)} and one of "
                             f"{list(TEXT_COMPONENTS)}; missing {missing}")
        self.bundle = loaded
        # The manifest names it (bundles from before that field: the one text component they hold).
        self.text_kind = bundle_io.text_kind(loaded.manifest, text[0])
        self.configs = {name: loaded.config(name) for name in COMPONENTS + (self.text_kind,)}
        self.layout = dict(loaded.layout)
        self.active_dims = tuple(int(d) for d in loaded.stats["ActiveDims"])
        self.sharding = BatchSharding(devices)
        mean, std = (np.asarray(loaded.stats[name], np.float32) for name in ("Mean", "Std"))
        if mean.shape[-1] == bundle_io.NUM_FEATURES:  # a 369-long Mean/Std: the VQ speaks the active dims only
            mean, std = mean[list(self.active_dims)], std[list(self.active_dims)]
        self.weights = self.sharding.replicate(pipeline.Weights(
            gpt=loaded.variables("gpt"), vq=vq.inference_variables(loaded.variables("vq")),
            controller=loaded.variables("controller"), mean=mean, std=std,
            const_fill=np.asarray(loaded.stats["ConstFill"], np.float32)))
        if self.text_kind == "clip":
            # On the device once: restored leaves are host arrays, and passing them to each call copied the tower.
            self.captions = CaptionEncoder(self.sharding.replicate(loaded.variables("clip")), self.configs["clip"])
        elif self.text_kind == "minilm":
            self.captions = SentenceEncoder.from_component(
                self.sharding.replicate(loaded.variables("minilm")), self.configs["minilm"],
                loaded.components["minilm"].meta, f"bundle {loaded.path}: components.minilm")
        else:
            self.captions = TableEncoder(loaded.variables("text"), self.configs["text"])
        self.controller_meta = loaded.components["controller"].meta
        self.controller_kind = caption_features.feature_kind(self.controller_meta, f"bundle {loaded.path}: controller")
        # The controller reads the body GPT's features unless it was trained on others (caption classes).
        self._own_controller_features = not (self.controller_kind == "clip" or
                                             (self.controller_kind == "seeded" and self.text_kind == "text") or
                                             (self.controller_kind == "minilm" and self.text_kind == "minilm"))
        self._signatures = set()

    @classmethod
    def load(cls, bundle_dir, devices=None, verify=True):
        """Load and validate a bundle (t2mjax.persistence.bundle); verify=False skips the file checksums."""
        return cls(bundle_io.load_bundle(bundle_dir, verify=verify), devices)

    # ------------------------------------------------------------------ limits, buckets, compilations

    @property
    def max_frames(self):
        return self.configs["controller"].max_frames

    @property
    def max_waypoints(self):
        return self.configs["controller"].max_waypoints

    @property
    def fps(self):
        return float(self.layout["fps"])

    @property
    def frames_per_token(self):
        return self.configs["vq"].frames_per_token

    @property
    def devices(self):
        return self.sharding.devices

    @property
    def signatures(self):
        """The distinct (pass name, PipelineSpec, input shapes) this engine has called: one compilation each."""
        return frozenset(self._signatures)

    @property
    def compile_count(self):
        return len(self._signatures)

    def spec(self, frames_bucket):
        gpt_cfg = self.configs["gpt"]
        first = pipeline.tokens_for(self.configs["vq"], frames_bucket)
        window = pipeline.sampler_window(gpt_cfg)
        return pipeline.PipelineSpec(
            gpt=gpt_cfg, vq=self.configs["vq"], controller=self.configs["controller"], active_dims=self.active_dims,
            root_mode=self.layout["root_mode"], face_sign=float(self.layout["face_sign"]), fps=self.fps,
            frames=frames_bucket, first_tokens=first, follow_tokens=first,
            max_tokens=first * (1 + pipeline.FOLLOW_UP_ROUNDS), window=window, keep=min(window, first))

    def continue_spec(self, frames_bucket, context_tokens):
        """The continuation's spec: `context_tokens` old tokens, then the first pass's token budget after them."""
        spec = self.spec(frames_bucket)
        return dataclasses.replace(spec, context_tokens=context_tokens, max_tokens=context_tokens + spec.max_tokens)

    def free_spec(self):
        spec = self.spec(buckets.frame_bucket(self.max_frames, self.max_frames))
        return dataclasses.replace(spec, max_tokens=spec.first_tokens)

    def _call(self, name, function, spec, *args):
        """function(spec, weights, *args), recording its signature (the jit cache key) as one compilation."""
        shapes = tuple((tuple(x.shape), str(x.dtype)) for x in jax.tree_util.tree_leaves(args))
        self._signatures.add((name, spec, shapes))
        return function(spec, self.weights, *args)

    # ------------------------------------------------------------------ captions

    @property
    def cache_hits(self):
        return self.captions.hits

    @property
    def cache_misses(self):
        return self.captions.misses

    def encode(self, captions):
        """Caption features float32 [B, C] (CLIP text tower, not normalised; or MiniLM's), cached by caption text."""
        captions = requests.check_captions(captions)
        for index, caption in enumerate(captions):
            if not isinstance(caption, str):
                raise ValueError(f"captions[{index}]: expected a str, got {type(caption).__name__}")
        return self.captions.encode(captions)

    # ------------------------------------------------------------------ generation

    def _request(self, rows, items):
        controller = None
        if self._own_controller_features:
            texts = [item for item in items if isinstance(item, str)]
            made = iter(caption_features.controller_caption_features(
                texts, self.controller_meta, self.configs["controller"].caption_dim, self.captions))
            controller = np.zeros((len(rows.T), self.configs["controller"].caption_dim), np.float32)
            for index, item in enumerate(items):  # a feature given as an array goes to both models
                row = next(made) if isinstance(item, str) else np.asarray(item, np.float32).reshape(-1)
                if row.shape != controller.shape[1:]:
                    raise ValueError(f"captions[{index}]: the controller reads {controller.shape[1]}-wide caption "
                                     f"features, got {row.shape[0]}")
                controller[index] = row
        leaves = (rows.caption, rows.waypoints, rows.mask, rows.T, rows.keys, controller)
        return pipeline.Request(*self.sharding.shard(leaves))

    def _follow_up_rounds(self, spec, request, out, batch):
        """Cap-and-reinfer rounds for the real rows whose body ran out: (out, rounds [padded])."""
        rounds = np.zeros(request.T.shape, np.int32)
        for round_index in range(1, pipeline.FOLLOW_UP_ROUNDS + 1):
            grow = np.asarray(out.needs_more).copy()
            grow[batch:] = False
            if not grow.any():
                break
            rounds += grow
            out = self._call("extend", pipeline.extend_jit, spec, request, out, self.sharding.shard(grow),
                             jnp.int32(round_index))
        return out, rounds

    def _cleanup(self, out, batch, enabled):
        """(out, per-row cleanup messages) with the stance feet pinned (t2mjax.geometry.cleanup) when enabled."""
        if not enabled:
            return out, [()] * batch
        features, joints, report = _cleaned(out.features, out.valid_len, self.fps)
        messages = cleanup.report_messages(jax.tree_util.tree_map(lambda x: np.asarray(x)[:batch], report))
        return out.replace(features=features, joints=joints), [tuple(m) for m in messages]

    def generate(self, captions, constraint_lists, T, key, min_batch=1, cleanup=True):
        """A batch of clips (list of Clip): caption b walks through constraint_lists[b] for T (or T[b]) frames.

        One jitted first pass for the whole batch (controller -> body GPT -> VQ decode -> recompose), then at most
        pipeline.FOLLOW_UP_ROUNDS jitted cap-and-reinfer rounds for the rows whose body ran out of travel.
        `key` is one PRNG key (row b draws with fold_in(key, b)) or a list of one key per row. With per-row keys a
        row's clip depends on its own caption, constraints, T and key only (not on its position or its batch
        mates) at a given padded batch size; `min_batch` fixes that size (the batch pads to the bucket of
        max(rows, min_batch)), which is how `t2mjax batch` makes a job's clip independent of its chunk. The same
        inputs give the same clip on any device count. The foot cleanup (t2mjax.geometry.cleanup; docs/CLEANUP.md) pins
        the stance feet after the recompose and adds its report to each clip's notes; cleanup=False returns the
        recompose as it is (what Engine.stream yields).
        """
        captions = requests.check_captions(captions)
        min_batch = requests.check_batch_size(min_batch)
        constraint_lists = list(constraint_lists)
        if len(constraint_lists) != len(captions):
            raise ValueError(f"constraint_lists: got {len(constraint_lists)} lists for {len(captions)} captions")
        for index, constraints in enumerate(constraint_lists):
            requests.check_constraints(constraints, self.max_waypoints, f"constraint_lists[{index}]")
        lengths = requests.check_lengths(T, len(captions), self.max_frames)
        features, names = features_of(self.captions, captions)
        rows = requests.pad_batch(features, constraint_lists, lengths, key, self.sharding.count, self.max_frames,
                                  self.max_waypoints, min_batch=min_batch)
        spec, request = self.spec(rows.frames), self._request(rows, captions)
        out = self._call("first_pass", pipeline.first_pass_jit, spec, request)
        out, rounds = self._follow_up_rounds(spec, request, out, rows.batch)
        out, cleaned = self._cleanup(out, rows.batch, cleanup)
        host = jax.tree_util.tree_map(np.asarray, out)
        return [self._clip(host, index, names[index], lengths[index], rows.waypoints[index][rows.mask[index]],
                           rounds[index], self._notes(names[index], constraint_lists[index]) + cleaned[index])
                for index in range(rows.batch)]

    def _notes(self, caption, constraints, start=None, frame_offset=0):
        """What to tell the user about a row: the training caption a text table matched, unreachable waypoints."""
        cfg = self.configs["controller"]
        matched = (self.captions.note(caption),) if caption and hasattr(self.captions, "note") else ()
        return matched + tuple(requests.speed_notes(constraints, cfg.max_path_speed, self.fps, start, frame_offset))

    @staticmethod
    def _clip(host, index, name, length, waypoints, rounds, notes=()):
        if not (np.isfinite(host.features[index, :length]).all() and np.isfinite(host.joints[index, :length]).all()):
            # Every request rule should rule this out; a clip of NaNs must not pass as a result.
            raise ValueError(f"captions[{index}]: the generated clip holds NaN or inf values; the request passed "
                               f"every rule, so this is a bug: please report the caption, waypoints, T and key")
        return Clip(caption=name, features=host.features[index, :length].astype(np.float32),
                    joints=host.joints[index, :length].astype(np.float32), valid_len=int(host.valid_len[index]),
                    path=host.P[index, :length], head=host.head[index, :length], delta=host.delta[index, :length],
                    waypoints=waypoints, tokens=host.ids[index, :host.lengths[index]],
                    follow_up_rounds=int(rounds), tau=host.tau[index, :length].astype(np.float32), notes=notes)

    def refine(self, clips, objectives=None, steps=refine_io.DEFAULT_STEPS, cleanup=True, weights=None, options=None):
        """Refine generated clips through the differentiable recompose (docs/REFINE.md): the body tokens stay,
        `steps` Adam steps move the path, the timing and the yaw offset to lower the weighted objectives
        (t2mjax.runtime.objectives; default objectives.DEFAULT, `weights` {name: weight} overrides). One jitted call for
        the batch; each clip's report (every objective before and after) goes into its notes. The body is
        re-placed from its tokens, so a cleaned clip's cleanup is redone on the refined one (cleanup=False: not).
        options: a refine.RefineOptions (learning rate, smoothing, which inputs move). Returns a list of Clip."""
        chosen = objectives_io.by_name(objectives_io.DEFAULT if objectives is None else objectives)
        chosen = objectives_io.with_weights(chosen, weights or {})
        # fps and the face sign are the bundle's, whatever the options say.
        options = dataclasses.replace(options or refine_io.RefineOptions(), face_sign=float(self.layout["face_sign"]),
                                      fps=self.fps)
        clips = list(clips)
        placement = refine_clips.placements(self, clips)
        shapes = tuple((tuple(x.shape), str(x.dtype)) for x in jax.tree_util.tree_leaves(placement))
        self._signatures.add(("refine", tuple(o.function for o in chosen), options, shapes))
        result = refine_io.refine(placement, chosen, steps, options)
        features, joints, valid = result.refined.features, result.refined.joints, placement.valid_len
        cleaned = [()] * len(clips)
        if cleanup:
            features, joints, report = _cleaned(features, valid, self.fps)
            cleaned = cleanup_io.report_messages(jax.tree_util.tree_map(lambda x: np.asarray(x)[:len(clips)], report))
        return refine_clips.refined_clips(clips, result, chosen, steps, features, joints, cleaned)

    def continue_clip(self, clip, frame, caption, constraints, T, key, cleanup=True):
        """Cap-and-reinfer (online adaptation): keep `clip`'s frames [0, frame), generate [frame, T) anew.

        `constraints` use the clip's absolute frame numbering and must lie in [frame + 1, T - 1]; T is the
        continued clip's total length, at most frame + max_frames. The result is one Clip of T frames
        (t2mjax/runtime/continuation.py). Jitted shapes depend on the segment's frame and waypoint buckets and the
        context length only, never on `frame`. The foot cleanup (on by default) runs on the new segment alone:
        the kept frames stay as they were, so a stance across `frame` is pinned on each side by its own part.
        """
        frame, T = continuation.check_frames(clip, frame, T, self.max_frames)
        requests.check_caption(caption)
        requests.check_constraints(constraints, self.max_waypoints)
        continuation.check_waypoints(constraints, frame, T)
        features, names = features_of(self.captions, [caption])
        start = continuation.start_of(clip, frame, pipeline.sampler_window(self.configs["gpt"]), self.frames_per_token)
        length = T - frame
        rows = requests.pad_batch(features, [constraints], [length], key, self.sharding.count, self.max_frames,
                                  self.max_waypoints, frame_offset=frame)
        padded = len(rows.T)
        resume = pipeline.Continuation(*self.sharding.shard((
            np.tile(start.context[None], (padded, 1)), np.full((padded,), start.start_tau, np.float32),
            np.tile(start.start[None].astype(np.float32), (padded, 1)), np.full((padded,), start.heading, np.float32))))
        spec, request = self.continue_spec(rows.frames, len(start.context)), self._request(rows, [caption])
        out = self._call("continue_pass", pipeline.continue_pass_jit, spec, request, resume)
        out, rounds = self._follow_up_rounds(spec, request, out, 1)
        out, cleaned = self._cleanup(out, 1, cleanup)
        waypoints = rows.waypoints[0][rows.mask[0]].copy()
        waypoints[:, 0] += frame
        notes = self._notes(names[0], constraints, start.start, frame) + cleaned[0]
        segment = self._clip(jax.tree_util.tree_map(np.asarray, out), 0, names[0], length, waypoints, rounds[0], notes)
        return continuation.join(clip, frame, start, segment, names[0], rounds[0], waypoints, self.frames_per_token)

    def stream(self, caption, constraints, T, key, chunk=streaming.DEFAULT_CHUNK):
        """generate's clip for one row as it is sampled: a generator of a StreamPath (the controller's path),
        then StreamChunks of `chunk` frames, each once the body tokens its frames depend on exist; the last
        chunk carries the Clip (t2mjax/runtime/streaming.py, docs/STREAMING.md). Frames equal generate's with
        cleanup=False for the key: the cleanup pins a stance span at its mean, which needs the span's end."""
        return streaming.stream(self, caption, constraints, T, key, chunk)

    def feats369(self, caption_or_feature, constraints, T, key, cleanup=True):
        """(features float32 [T, 369], valid_len): the body on the controller's path (model card, feats369), with
        the foot cleanup unless cleanup=False (the model card's feats369 has none)."""
        result = self.generate([caption_or_feature], [constraints], T, key, cleanup=cleanup)[0]
        return result.features, result.valid_len

    def free369(self, caption, key):
        """(features float32 [F, 369], F): the body's own motion and root, ended by its own END (free369)."""
        if not isinstance(caption, str) or not caption.strip():
            raise ValueError("caption: must be a non-empty string")
        padded = buckets.batch_bucket(1, self.sharding.count)
        caption_BC = np.zeros((padded, self.captions.width), np.float32)
        caption_BC[:1] = self.captions.encode([caption])
        keys = self.sharding.shard(requests.row_keys(key, 1, padded))
        out = self._call("free_pass", pipeline.free_pass_jit, self.free_spec(), self.sharding.shard(caption_BC), keys)
        frames = int(out.frames[0])
        return np.asarray(out.features[0, :frames], np.float32), frames

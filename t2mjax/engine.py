"""The Engine: a loaded bundle that turns captions + waypoints into [T, 369] motion (the model card's API).

Axis letters: B batch, T frames, K waypoints, C caption feature width, J joints (30).

    engine = Engine.load("bundle/")
    features, valid_len = engine.feats369("a neutral paced forward walk", constraints, T=200, key=key)
    features, frames = engine.free369("A person jogs forward at a steady pace.", key)
    clips = engine.generate(captions, constraint_lists, T, key)   # one jitted first pass per batch
    longer = engine.continue_clip(clips[0], 120, "a person jogs", constraints, T=300, key=key)  # online adaptation

The passes themselves are in t2mjax/pipeline.py (pure, jitted, bucketed; the body-length rule is written
there). The batch axis is sharded over jax.devices() with a NamedSharding on a 1-D 'batch' mesh; the batch
is padded to a multiple of the device count, so one code path serves 1 or N devices. Caption features are
cached by caption text. `generate_to_files` and `generate_batch_to_files` are what the `t2mjax generate` and
`t2mjax batch` commands call.
"""

import dataclasses
import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from t2mjax import bundle as bundle_io
from t2mjax import clip, motion, pipeline, tokenizer
from t2mjax import controller as ctrl
from t2mjax import gpt as gpt_model
from t2mjax import vq as vq_model
from t2mjax.constraints import ConstraintList

COMPONENT_KINDS = {
    "clip": (clip.CLIPTextConfig, clip.param_shapes),
    "vq": (vq_model.VQConfig, vq_model.abstract_variables),
    "gpt": (gpt_model.GPTConfig, gpt_model.param_shapes),
    "controller": (ctrl.ControllerConfig, ctrl.param_shapes),
}
DEFAULT_BATCH_SIZE = 16


@dataclasses.dataclass(frozen=True)
class Clip:
    """One generated clip. Frames from valid_len on hold the last valid frame (the body ran out of travel)."""

    caption: str
    features: np.ndarray  # [T, 369] float32, absolute root layout, root on the controller path
    joints: np.ndarray  # [T, J, 3] global joint positions
    valid_len: int
    path: np.ndarray  # [T, 2] the controller's P
    head: np.ndarray  # [T] integrated travel heading (psi convention)
    delta: np.ndarray  # [T] yaw offset
    waypoints: np.ndarray  # [K, 3] (frame, x, z), the real ones only
    tokens: np.ndarray  # [N] body token ids
    follow_up_rounds: int  # cap-and-reinfer rounds this row took part in (summed over continued segments)
    # [T] float32: the body frame shown at each frame, in the decode of `tokens` (token i covers body frames
    # 4i .. 4i + 3); it is how continue_clip knows which tokens the clip had consumed by a frame.
    tau: np.ndarray


def _expected_tree(name, kind, config):
    if name not in COMPONENT_KINDS:
        raise ValueError(f"components.{name}: not an engine component")
    config_class, shapes = COMPONENT_KINDS[name]
    if kind != config_class.__name__:
        raise ValueError(f"components.{name}.kind: expected {config_class.__name__!r}, got {kind!r}")
    return shapes(config_class.from_dict(config))


def _check_key(key):
    if hasattr(key, "dtype") and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    key = jnp.asarray(key)
    if key.shape != (2,) or key.dtype != jnp.uint32:
        raise ValueError(f"key: expected one PRNG key (jax.random.PRNGKey(seed) or jax.random.key(seed)), "
                         f"got shape {key.shape} dtype {key.dtype}")
    return key


class Engine:
    """A bundle ready to generate. Build with Engine.load(bundle_dir)."""

    def __init__(self, loaded, devices=None):
        self.bundle = loaded
        self.configs = {name: COMPONENT_KINDS[name][0].from_dict(loaded.configs[name]) for name in COMPONENT_KINDS}
        self._check_consistent()
        self.layout = dict(loaded.layout)
        self.stats_np = {name: np.asarray(value) for name, value in loaded.stats.items()}
        self.active_dims = tuple(int(d) for d in self.stats_np["ActiveDims"])
        self.devices = list(jax.devices() if devices is None else devices)
        self.mesh = Mesh(np.array(self.devices), ("batch",))
        self._replicated = NamedSharding(self.mesh, PartitionSpec())
        self._batched = NamedSharding(self.mesh, PartitionSpec("batch"))
        params = {name: loaded.params[name] for name in ("gpt", "vq", "controller")}
        params["vq"] = vq_model.inference_variables(params["vq"])
        self.params = jax.device_put(params, self._replicated)
        # On the device once: restored leaves are host arrays, and passing them to each jitted call copied
        # the tower's 250 MB every time (two thirds of a batch-1 encode).
        self.clip_params = jax.device_put(loaded.params["clip"], self._replicated)
        self.stats = jax.device_put({k: jnp.asarray(v, jnp.float32 if k != "ActiveDims" else jnp.int32)
                                     for k, v in self.stats_np.items() if k != "ActiveDims"}, self._replicated)
        self._feature_cache = {}
        self.cache_hits = 0
        self.cache_misses = 0
        self._signatures = set()

    @classmethod
    def load(cls, bundle_dir, devices=None):
        """Load and validate a bundle (t2mjax.bundle); every tree is checked against its config's shapes."""
        return cls(bundle_io.load_bundle(bundle_dir, _expected_tree), devices)

    def _check_consistent(self):
        c = self.configs
        feature = c["clip"].embed_dim
        rules = [
            (c["gpt"].clip_dim == feature, f"gpt.clip_dim {c['gpt'].clip_dim} must equal clip.embed_dim {feature}"),
            (c["controller"].caption_dim == feature,
             f"controller.caption_dim {c['controller'].caption_dim} must equal clip.embed_dim {feature}"),
            (c["vq"].nb_code == c["gpt"].num_vq, f"vq.nb_code {c['vq'].nb_code} must equal gpt.num_vq {c['gpt'].num_vq}"),
            (c["vq"].input_width == bundle_io.NUM_ACTIVE,
             f"vq.input_width {c['vq'].input_width} must be the {bundle_io.NUM_ACTIVE} active dims"),
            (c["vq"].frames_per_token == gpt_model.FRAMES_PER_TOKEN,
             f"vq frames per token {c['vq'].frames_per_token} must be {gpt_model.FRAMES_PER_TOKEN}"),
            (c["clip"].context_length == tokenizer.CONTEXT_LENGTH and c["clip"].vocab_size == tokenizer.VOCAB_SIZE,
             f"clip context_length/vocab_size must be {tokenizer.CONTEXT_LENGTH}/{tokenizer.VOCAB_SIZE} (the "
             f"CLIP tokenizer), got {c['clip'].context_length}/{c['clip'].vocab_size}"),
        ]
        for ok, message in rules:
            if not ok:
                raise ValueError(f"bundle {self.bundle.path}: components: {message}")

    # ------------------------------------------------------------------ limits and buckets

    @property
    def max_frames(self):
        return self.configs["controller"].max_frames

    @property
    def max_waypoints(self):
        return self.configs["controller"].max_waypoints

    @property
    def signatures(self):
        """The distinct (pass name, PipelineSpec, input shapes) this engine has called: one compilation each."""
        return frozenset(self._signatures)

    @property
    def compile_count(self):
        """How many distinct jitted signatures this engine has used (what tests and benchmarks read)."""
        return len(self._signatures)

    def spec(self, frames_bucket):
        gpt_cfg = self.configs["gpt"]
        first = gpt_model.tokens_for_frames(frames_bucket)
        window = pipeline.sampler_window(gpt_cfg)
        return pipeline.PipelineSpec(
            gpt=gpt_cfg, vq=self.configs["vq"], controller=self.configs["controller"], active_dims=self.active_dims,
            root_mode=self.layout["root_mode"], face_sign=float(self.layout["face_sign"]), fps=float(self.layout["fps"]),
            frames=frames_bucket, first_tokens=first, follow_tokens=first,
            max_tokens=first * (1 + pipeline.FOLLOW_UP_ROUNDS), window=window, keep=min(window, first))

    def free_spec(self):
        spec = self.spec(pipeline.frame_bucket(self.max_frames, self.max_frames))
        return dataclasses.replace(spec, max_tokens=spec.first_tokens)

    def _call(self, name, function, spec, *args):
        shapes = tuple((tuple(x.shape), str(x.dtype)) for x in jax.tree_util.tree_leaves(args))
        self._signatures.add((name, spec, shapes))
        return function(spec, *args)

    # ------------------------------------------------------------------ captions

    def encode(self, captions):
        """Caption features float32 [B, C] (CLIP text tower, not normalised), cached by caption text."""
        captions = _check_captions(captions)
        missing = list(dict.fromkeys(c for c in captions if c not in self._feature_cache))
        self.cache_hits += len(captions) - len(missing)  # a caption repeated within one call is encoded once
        self.cache_misses += len(missing)
        if missing:
            ids = tokenizer.tokenize(missing)
            features = np.asarray(clip.encode_text(self.clip_params, self.configs["clip"], ids), np.float32)
            self._feature_cache.update(zip(missing, features))
        return np.stack([self._feature_cache[c] for c in captions])

    def _features(self, captions_or_features):
        """Strings are encoded (cached); arrays [C] / [1, C] are caption features used as they are."""
        width = self.configs["clip"].embed_dim
        texts = [item for item in captions_or_features if isinstance(item, str)]
        encoded = iter(self.encode(texts)) if texts else iter(())  # one CLIP call for all new captions
        rows, names = [], []
        for index, item in enumerate(captions_or_features):
            if isinstance(item, str):
                rows.append(next(encoded))
                names.append(item)
                continue
            feature = np.asarray(item, np.float32).reshape(-1)
            if feature.shape != (width,) or not np.all(np.isfinite(feature)):
                raise ValueError(f"captions[{index}]: a caption feature must be {width} finite numbers "
                                 f"(shape [{width}] or [1, {width}]), got shape {np.shape(item)}")
            rows.append(feature)
            names.append("")
        return np.stack(rows), names

    # ------------------------------------------------------------------ generation

    def _check_lengths(self, T, batch):
        lengths = list(T) if isinstance(T, (list, tuple, np.ndarray)) else [T] * batch
        if len(lengths) != batch:
            raise ValueError(f"T: got {len(lengths)} clip lengths for {batch} captions")
        for index, length in enumerate(lengths):
            if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or not 1 <= length <= self.max_frames:
                where = "T" if len(set(map(repr, lengths))) == 1 else f"T[{index}]"
                raise ValueError(f"{where}: must be an integer in [1, max_frames] = [1, {self.max_frames}], got {length!r}")
        return [int(length) for length in lengths]

    def _shard(self, tree):
        return jax.device_put(tree, self._batched)

    def generate(self, captions, constraint_lists, T, key):
        """A batch of clips (list of Clip): caption b walks through constraint_lists[b] for T (or T[b]) frames.

        One jitted first pass for the whole batch (controller -> body GPT -> VQ decode -> recompose), then at
        most pipeline.FOLLOW_UP_ROUNDS jitted cap-and-reinfer rounds for the rows whose body ran out of travel.
        Row b's randomness is (key, b): the same inputs in the same row give the same clip on any device count.
        """
        captions = list(captions) if not isinstance(captions, str) else captions
        if isinstance(captions, str):
            raise ValueError("captions: expected a list of captions, got a single str (wrap it in a list)")
        if not captions:
            raise ValueError("captions: the list is empty; at least one caption is required")
        for index, caption in enumerate(captions):
            if isinstance(caption, str) and not caption.strip():
                raise ValueError(f"captions[{index}]: must not be empty")
        constraint_lists = list(constraint_lists)
        if len(constraint_lists) != len(captions):
            raise ValueError(f"constraint_lists: got {len(constraint_lists)} lists for {len(captions)} captions")
        for index, constraints in enumerate(constraint_lists):
            if not isinstance(constraints, ConstraintList):
                raise ValueError(f"constraint_lists[{index}]: expected a ConstraintList, got {type(constraints).__name__}")
            if len(constraints) > self.max_waypoints:
                raise ValueError(f"constraint_lists[{index}]: {len(constraints)} waypoints is more than "
                                 f"max_waypoints = {self.max_waypoints}")
        lengths = self._check_lengths(T, len(captions))
        key = _check_key(key)
        feats_BC, names = self._features(captions)

        batch = len(captions)
        padded = pipeline.batch_bucket(batch, len(self.devices))
        frames = pipeline.frame_bucket(max(lengths), self.max_frames)
        count = pipeline.waypoint_bucket(max(1, max(len(c) for c in constraint_lists)), self.max_waypoints)
        waypoints = np.zeros((padded, count, 3), np.float32)
        mask = np.zeros((padded, count), bool)
        for index, (constraints, length) in enumerate(zip(constraint_lists, lengths)):
            try:
                waypoints[index], mask[index] = constraints.to_arrays(length, count)
            except ValueError as error:
                raise ValueError(f"constraint_lists[{index}]: {error}") from None
        feats = np.zeros((padded, feats_BC.shape[1]), np.float32)
        feats[:batch] = feats_BC
        T_B = np.full((padded,), lengths[0], np.int32)
        T_B[:batch] = lengths

        spec = self.spec(frames)
        feats_d, waypoints_d, mask_d, T_d = self._shard((feats, waypoints, mask, T_B))
        key_d = jax.device_put(key, self._replicated)
        out = self._call("first_pass", pipeline.first_pass_jit, spec, self.params, self.stats, feats_d, waypoints_d,
                         mask_d, T_d, key_d)
        out, rounds = self._follow_up_rounds(spec, feats_d, out, T_d, key_d, batch, padded)
        host = jax.tree_util.tree_map(np.asarray, out)
        clips = []
        for index in range(batch):
            length = lengths[index]
            real = mask[index]
            clips.append(Clip(
                caption=names[index], features=host["features"][index, :length].astype(np.float32),
                joints=host["joints"][index, :length].astype(np.float32), valid_len=int(host["valid_len"][index]),
                path=host["P"][index, :length], head=host["head"][index, :length], delta=host["delta"][index, :length],
                waypoints=waypoints[index][real], tokens=host["ids"][index, :host["lengths"][index]],
                follow_up_rounds=int(rounds[index]), tau=host["tau"][index, :length].astype(np.float32)))
        return clips

    def _follow_up_rounds(self, spec, feats_d, out, T_d, key_d, batch, padded):
        """Cap-and-reinfer rounds (pipeline.extend) for the real rows whose body ran out: (out, rounds [padded])."""
        rounds = np.zeros((padded,), np.int32)
        for round_index in range(1, pipeline.FOLLOW_UP_ROUNDS + 1):
            grow = np.asarray(out["needs_more"]).copy()
            grow[batch:] = False
            if not grow.any():
                break
            rounds += grow
            out = self._call("extend", pipeline.extend_jit, spec, self.params, self.stats, feats_d, out["ids"],
                             out["lengths"], self._shard(grow), out["P"], out["head"], out["delta"], T_d, key_d,
                             jnp.int32(round_index), out["start_tau"])
        return out, rounds

    def continue_spec(self, frames_bucket, context_tokens):
        """The continuation's spec: `context_tokens` old tokens, then the first pass's token budget after them."""
        spec = self.spec(frames_bucket)
        return dataclasses.replace(spec, context_tokens=context_tokens,
                                   max_tokens=context_tokens + spec.max_tokens)

    def continue_clip(self, clip_result, frame, caption, constraints, T, key):
        """Cap-and-reinfer (online adaptation): keep `clip_result`'s frames [0, frame), generate [frame, T) anew.

        clip_result is a Clip from generate (or from continue_clip). The new segment:
        - body: gpt.continue_sample under the new caption, with the K clip tokens that end at the last token the
          clip had consumed by `frame` as context (K = the sampler window, or all the clip's tokens when it has
          fewer). Consumed = ceil(tau[frame] / 4), tau the body frame the clip showed there. When fewer than K
          tokens were consumed, the context is the clip's first K tokens: the old body plays on to token K
          before the new tokens take over. The recompose starts at the body frame the clip was showing.
        - controller: restarts at the clip's root (x, z) at `frame` with its travel heading head[frame], through
          controller.rollout's start / start_heading, steered by `constraints` (a ConstraintList in the clip's
          absolute frame numbering). Waypoints must lie in [frame + 1, T - 1]: one at or before `frame` is an
          error (those frames are kept as they are), not dropped.
        - the same follow-up rounds as generate when the body runs out of travel.
        The result is one Clip of T frames: frames before `frame` are the old ones, root[frame] is the old
        root[frame] (the controller starts there), waypoints are the old ones before `frame` plus the new.
        From a held frame (frame >= valid_len) it continues from the held pose (the state at valid_len - 1),
        the held frames before `frame` stay as a pause, and valid_len becomes frame + the new segment's.
        T is the continued clip's total length, at most frame + max_frames. Jitted shapes depend on the new
        segment's frame bucket, the waypoint bucket and K only, never on `frame`.
        """
        if not isinstance(clip_result, Clip):
            raise ValueError(f"clip: expected a Clip from Engine.generate or Engine.continue_clip, got "
                             f"{type(clip_result).__name__}")
        old_frames = len(clip_result.features)
        if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or not 0 <= frame < old_frames:
            raise ValueError(f"frame: must be an integer in [0, T_clip - 1] = [0, {old_frames - 1}] (the clip's "
                             f"frames), got {frame!r}")
        frame = int(frame)
        if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or not frame < T <= frame + self.max_frames:
            raise ValueError(f"T: the continued clip's length must be an integer in [frame + 1, frame + max_frames] "
                             f"= [{frame + 1}, {frame + self.max_frames}], got {T!r}")
        T = int(T)
        if isinstance(caption, str) and not caption.strip():
            raise ValueError("caption: must not be empty")
        if not isinstance(constraints, ConstraintList):
            raise ValueError(f"constraints: expected a ConstraintList, got {type(constraints).__name__}")
        if len(constraints) > self.max_waypoints:
            raise ValueError(f"constraints: {len(constraints)} waypoints is more than max_waypoints = "
                             f"{self.max_waypoints}")
        early = [f for f in constraints.frames if f <= frame]
        if early:
            raise ValueError(f"constraints: waypoint frame {min(early)} is at or before the continuation frame "
                             f"{frame}; frames before {frame} are kept and the clip stands at frame {frame}, so "
                             f"waypoints must be in [frame + 1, T - 1] = [{frame + 1}, {T - 1}]")
        key = _check_key(key)
        feats_BC, names = self._features([caption])
        tokens = np.asarray(clip_result.tokens, np.int32)
        if tokens.ndim != 1 or not len(tokens):
            raise ValueError(f"clip.tokens: expected a non-empty [N] array, got shape {tokens.shape}")

        state = min(frame, max(int(clip_result.valid_len), 1) - 1)  # a held frame stands in the last valid state
        tau = float(clip_result.tau[state])
        consumed = int(np.clip(np.ceil(tau / gpt_model.FRAMES_PER_TOKEN), 0, len(tokens)))
        context = min(pipeline.sampler_window(self.configs["gpt"]), len(tokens))
        first_context = int(np.clip(consumed - context, 0, len(tokens) - context))

        length = T - frame
        padded = pipeline.batch_bucket(1, len(self.devices))
        count = pipeline.waypoint_bucket(max(1, len(constraints)), self.max_waypoints)
        waypoints = np.zeros((padded, count, 3), np.float32)
        mask = np.zeros((padded, count), bool)
        waypoints[0], mask[0] = constraints.to_arrays(T, count)
        absolute = waypoints[0][mask[0]].copy()
        waypoints[0, mask[0], 0] -= frame  # the segment's own frame numbering; all >= 1, so `start` is P[0]
        rows = dict(
            feats=np.zeros((padded, feats_BC.shape[1]), np.float32),
            context=np.zeros((padded, context), np.int32),
            start_tau=np.zeros((padded,), np.float32),
            start=np.zeros((padded, 2), np.float32),
            heading=np.zeros((padded,), np.float32),
            T=np.full((padded,), length, np.int32),
        )
        rows["feats"][:] = feats_BC[0]
        rows["context"][:] = tokens[first_context:first_context + context]
        rows["start_tau"][:] = tau - gpt_model.FRAMES_PER_TOKEN * first_context
        rows["start"][:] = clip_result.features[frame, [0, 2]]
        rows["heading"][:] = clip_result.head[state]

        spec = self.continue_spec(pipeline.frame_bucket(length, self.max_frames), context)
        feats_d, context_d, start_tau_d, start_d, heading_d, waypoints_d, mask_d, T_d = self._shard(
            (rows["feats"], rows["context"], rows["start_tau"], rows["start"], rows["heading"], waypoints, mask,
             rows["T"]))
        key_d = jax.device_put(key, self._replicated)
        out = self._call("continue_pass", pipeline.continue_pass_jit, spec, self.params, self.stats, feats_d,
                         context_d, start_tau_d, start_d, heading_d, waypoints_d, mask_d, T_d, key_d)
        out, rounds = self._follow_up_rounds(spec, feats_d, out, T_d, key_d, 1, padded)
        host = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], out)

        def joined(old, new):
            return np.concatenate([np.asarray(old)[:frame], np.asarray(new)[:length]]).astype(np.float32)

        old_waypoints = np.asarray(clip_result.waypoints, np.float32).reshape(-1, 3)
        return Clip(
            caption=names[0], features=joined(clip_result.features, host["features"]),
            joints=joined(clip_result.joints, host["joints"]), valid_len=frame + int(host["valid_len"]),
            path=joined(clip_result.path, host["P"]), head=joined(clip_result.head, host["head"]),
            delta=joined(clip_result.delta, host["delta"]),
            waypoints=np.concatenate([old_waypoints[old_waypoints[:, 0] < frame], absolute]),
            tokens=np.concatenate([tokens[:first_context], host["ids"][:host["lengths"]]]).astype(np.int32),
            follow_up_rounds=int(clip_result.follow_up_rounds) + int(rounds[0]),
            tau=joined(clip_result.tau, host["tau"] + gpt_model.FRAMES_PER_TOKEN * first_context))

    def feats369(self, caption_or_feature, constraints, T, key):
        """(features float32 [T, 369], valid_len): the body on the controller's path (model card, feats369)."""
        result = self.generate([caption_or_feature], [constraints], T, key)[0]
        return result.features, result.valid_len

    def free369(self, caption, key):
        """(features float32 [F, 369], F): the body's own motion and root, ended by its own END (free369)."""
        if not isinstance(caption, str) or not caption.strip():
            raise ValueError("caption: must be a non-empty string")
        feats_BC = self.encode([caption])
        padded = pipeline.batch_bucket(1, len(self.devices))
        feats = np.zeros((padded, feats_BC.shape[1]), np.float32)
        feats[:1] = feats_BC
        out = self._call("free_pass", pipeline.free_pass_jit, self.free_spec(), self.params, self.stats,
                         self._shard(feats), jax.device_put(_check_key(key), self._replicated))
        frames = int(out["frames"][0])
        return np.asarray(out["features"][0, :frames], np.float32), frames


def _check_captions(captions):
    if isinstance(captions, str):
        raise ValueError("captions: expected a list of strings, got a single str (wrap it in a list)")
    captions = list(captions)
    if not captions:
        raise ValueError("captions: the list is empty; at least one caption is required")
    for index, caption in enumerate(captions):
        if not isinstance(caption, str):
            raise ValueError(f"captions[{index}]: expected a str, got {type(caption).__name__}")
        if not caption.strip():
            raise ValueError(f"captions[{index}]: must not be empty")
    return captions


# ---------------------------------------------------------------------- files (the CLI's library calls)

def save_clip(path, clip_result, seed=None, fps=30.0):
    """clip.npz: features [T, 369], joints [T, 30, 3], valid_len, controller_path [T, 2] (P), head, delta,
    waypoints [K, 3], caption, tokens, fps, follow_up_rounds (and seed when given). The keys are the ones
    t2mjax.render.render_clip_file reads."""
    arrays = dict(features=clip_result.features, joints=clip_result.joints, valid_len=np.int32(clip_result.valid_len),
                  controller_path=clip_result.path, head=clip_result.head, delta=clip_result.delta,
                  waypoints=clip_result.waypoints, caption=np.str_(clip_result.caption), tokens=clip_result.tokens,
                  fps=np.float32(fps), follow_up_rounds=np.int32(clip_result.follow_up_rounds))
    if seed is not None:
        arrays["seed"] = np.int64(seed)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = path.with_name(f".{path.stem}.partial.npz")
    np.savez(staging, **arrays)
    os.replace(staging, path)
    return path


def write_bvh_for(path, features, joints, fps=30.0, units="m"):
    """BVH of a generated clip: the root from `joints`, the limbs from the features' global rotations.

    Generated positions and rot6d are predicted separately and disagree, so the file holds the pose the
    rotations define (no tolerance against `joints`); returns the deviation write_bvh measured (metres).
    """
    from t2mjax import bvh

    rotations = np.asarray(motion.global_rotations(jnp.asarray(features)), np.float64)
    return bvh.write_bvh(path, np.asarray(joints, np.float64), rotations, fps=fps, units=units, tolerance_m=None)


def generate_to_files(bundle_dir, caption, waypoints, frames, seed, out, mp4=None, gif=None, bvh=None, bvh_units="m"):
    """`t2mjax generate`: one clip -> out (.npz), optionally an mp4/gif and a BVH. Returns the Clip."""
    engine = Engine.load(bundle_dir)
    waypoints = ConstraintList.empty() if waypoints is None else waypoints
    result = engine.generate([caption], [waypoints], frames, jax.random.PRNGKey(seed))[0]
    fps = float(engine.layout["fps"])
    save_clip(out, result, seed=seed, fps=fps)
    print(f"{out}: {frames} frames, valid {result.valid_len}, {len(result.tokens)} body tokens "
          f"({result.follow_up_rounds} follow-up rounds)")
    if mp4 or gif:
        from t2mjax import render

        render.render_clip_file(out, mp4=mp4, gif=gif)
    if bvh:
        deviation = write_bvh_for(bvh, result.features, result.joints, fps=fps, units=bvh_units)
        print(f"{bvh}: rotation-driven pose, {deviation:.3g} m from the generated joint positions")
    return result


def generate_batch_to_files(bundle_dir, jobs, out_dir, batch_size=None, mp4=False, bvh=False, force=False):
    """`t2mjax batch`: jobs (cli.parse_jobs dicts) -> out_dir/<name>.npz (+ .mp4, .bvh).

    Jobs are grouped by (seed, frame bucket, waypoint bucket) and run batch_size at a time, one jitted first
    pass per group chunk; a job's seed keys its group, and its row in the chunk picks its draws.
    """
    from tqdm import tqdm

    from t2mjax import render

    batch_size = DEFAULT_BATCH_SIZE if batch_size is None else batch_size
    out_dir = pathlib.Path(out_dir)
    planned = [out_dir / f"{job['name']}{suffix}" for job in jobs
               for suffix in (".npz",) + ((".mp4",) if mp4 else ()) + ((".bvh",) if bvh else ())]
    existing = [str(p) for p in planned if p.exists()]
    if existing and not force:
        raise FileExistsError(f"{existing[0]}: already exists ({len(existing)} outputs do; pass --force to overwrite)")
    out_dir.mkdir(parents=True, exist_ok=True)
    engine = Engine.load(bundle_dir)
    fps = float(engine.layout["fps"])
    groups = {}
    for job in jobs:
        bucket = (job["seed"], pipeline.frame_bucket(job["frames"], engine.max_frames),
                  pipeline.waypoint_bucket(max(1, len(job["waypoints"])), engine.max_waypoints))
        groups.setdefault(bucket, []).append(job)
    with tqdm(total=len(jobs), unit="clip", desc="t2mjax batch") as progress:
        for (seed, _, _), members in groups.items():
            for start in range(0, len(members), batch_size):
                chunk = members[start:start + batch_size]
                results = engine.generate([j["caption"] for j in chunk], [j["waypoints"] for j in chunk],
                                          [j["frames"] for j in chunk], jax.random.PRNGKey(seed))
                for job, result in zip(chunk, results):
                    target = out_dir / f"{job['name']}.npz"
                    save_clip(target, result, seed=seed, fps=fps)
                    if mp4:
                        render.render_clip_file(target, mp4=str(out_dir / f"{job['name']}.mp4"))
                    if bvh:
                        write_bvh_for(out_dir / f"{job['name']}.bvh", result.features, result.joints, fps=fps)
                progress.update(len(chunk))
    return len(jobs)

"""Cap-and-reinfer from inside a clip (Engine.continue_clip): where the new segment starts, and the stitching.

The rule (docs/PIPELINE.md, "Continuing a clip"): keep the clip's frames [0, frame); the body GPT continues
under the new caption from the K clip tokens ending at the last token the clip had consumed by `frame`
(consumed = ceil(tau[frame] / 4)); the controller restarts at the clip's root and travel heading there; the
recompose starts at the body frame the clip was showing. From a held frame (frame >= valid_len) the state at
valid_len - 1 stands in, and the held frames before `frame` stay as a pause.
"""

import dataclasses

import numpy as np

from t2mjax.runtime.results import Clip


@dataclasses.dataclass(frozen=True)
class Start:
    context: np.ndarray  # [K] token ids given to the GPT as context
    first_context: int  # index of context[0] in the clip's tokens
    start_tau: float  # body frame of the context's decode that the clip showed at `state`
    start: np.ndarray  # [2] root (x, z) at `frame`
    heading: float  # travel heading at the state frame


def check_frames(clip, frame, T, max_frames):
    """The rules on (frame, T) for continuing `clip` (a Clip of the engine)."""
    if not isinstance(clip, Clip):
        raise ValueError(f"clip: expected a Clip from Engine.generate or Engine.continue_clip, got {type(clip).__name__}")
    old_frames = len(clip.features)
    if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or not 0 <= frame < old_frames:
        raise ValueError(f"frame: must be an integer in [0, T_clip - 1] = [0, {old_frames - 1}] (the clip's frames), "
                         f"got {frame!r}")
    if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or not frame < T <= frame + max_frames:
        raise ValueError(f"T: the continued clip's length must be an integer in [frame + 1, frame + max_frames] = "
                         f"[{frame + 1}, {frame + max_frames}], got {T!r}")
    tokens = np.asarray(clip.tokens)
    if tokens.ndim != 1 or not len(tokens):
        raise ValueError(f"clip.tokens: expected a non-empty [N] array, got shape {tokens.shape}")
    return int(frame), int(T)


def check_waypoints(constraints, frame, T):
    early = [f for f in constraints.frames if f <= frame]
    if early:
        raise ValueError(f"constraints: waypoint frame {min(early)} is at or before the continuation frame {frame}; "
                         f"frames before {frame} are kept and the clip stands at frame {frame}, so waypoints must be in "
                         f"[frame + 1, T - 1] = [{frame + 1}, {T - 1}]")


def start_of(clip, frame, window, frames_per_token):
    """Where the new segment starts (module docstring)."""
    tokens = np.asarray(clip.tokens, np.int32)
    state = min(frame, max(int(clip.valid_len), 1) - 1)  # a held frame stands in the last valid state
    tau = float(clip.tau[state])
    consumed = int(np.clip(np.ceil(tau / frames_per_token), 0, len(tokens)))
    context = min(window, len(tokens))
    first_context = int(np.clip(consumed - context, 0, len(tokens) - context))
    return Start(context=tokens[first_context:first_context + context], first_context=first_context,
                 start_tau=tau - frames_per_token * first_context, start=np.asarray(clip.features[frame, [0, 2]]),
                 heading=float(clip.head[state]))


def join(clip, frame, start, segment, caption, rounds, new_waypoints, frames_per_token):
    """One Clip: the old frames [0, frame), then the new segment (a Clip of the segment's own frames)."""

    def joined(old, new):
        return np.concatenate([np.asarray(old)[:frame], np.asarray(new)]).astype(np.float32)

    old_waypoints = np.asarray(clip.waypoints, np.float32).reshape(-1, 3)
    return Clip(
        caption=caption, features=joined(clip.features, segment.features), joints=joined(clip.joints, segment.joints),
        valid_len=frame + int(segment.valid_len), path=joined(clip.path, segment.path),
        head=joined(clip.head, segment.head), delta=joined(clip.delta, segment.delta),
        waypoints=np.concatenate([old_waypoints[old_waypoints[:, 0] < frame], new_waypoints]),
        tokens=np.concatenate([np.asarray(clip.tokens)[:start.first_context], segment.tokens]).astype(np.int32),
        follow_up_rounds=int(clip.follow_up_rounds) + int(rounds),
        tau=joined(clip.tau, segment.tau + frames_per_token * start.first_context),
        notes=tuple(clip.notes) + tuple(segment.notes))

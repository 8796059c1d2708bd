"""Procedural root paths with a ground-truth facing per frame: the controller's synthetic training set.

Axis letters: N paths, T frames. Angles are psi = atan2(dz, dx) (t2mjax/geometry/angles.py). Metres, 30 fps.

Each path belongs to a caption class:
- "walk": 0.9-1.7 m/s, facing = travel direction;
- "jog": 2.2-3.2 m/s, facing = travel direction;
- "walk backward": 0.5-1.0 m/s, facing = travel direction + pi.
A path is a sequence of segments of 20-60 frames, each one of
- straight: a new target speed within the class range;
- curve: a constant target turn rate of 20-70 deg/s, either side;
- stop: target speed 0; in forward classes, with probability 0.6, a turn in place by 45-150 deg (either side):
  once stopped (and if at least 12 frames of the segment remain), the facing rotates on a smoothstep profile
  and the walk resumes in the new direction.
Speed follows its target under an acceleration limit (0.12 m/s per frame) and the turn rate under an angular
acceleration limit (3 deg/s per frame), so speed and heading are smooth; the path starts at the origin with a
random heading, half the time from rest. Travel only turns while moving (the character does not orbit a point).
"""

import numpy as np

from t2mjax.text.caption_features import CAPTION_CLASSES

CLASS_PROBABILITIES = (0.45, 0.3, 0.25)
SPEED_RANGES = {"walk": (0.9, 1.7), "jog": (2.2, 3.2), "walk backward": (0.5, 1.0)}  # m/s
SEGMENT_FRAMES = (20, 60)
SEGMENT_PROBABILITIES = {"straight": 0.4, "curve": 0.35, "stop": 0.25}
TURN_RATE_DEG = (20.0, 70.0)  # deg/s, curves
IN_PLACE_DEG = (45.0, 150.0)
IN_PLACE_PROBABILITY = 0.6
ACCELERATION = 0.12  # m/s per frame
ANGULAR_ACCELERATION = np.radians(3.0)  # rad/s per frame
STOPPED_SPEED = 0.05  # m/s: below this the in-place turn may run
MIN_TURN_FRAMES = 12
FPS = 30.0


def _segment_targets(rng, T, caption_class):
    """Per-frame targets for one path: speed (m/s), turn rate (rad/s), in-place turn angle of the segment, segment id."""
    speed = np.zeros(T)
    turn_rate = np.zeros(T)
    in_place = np.zeros(T)
    segment = np.zeros(T, np.int64)
    low, high = SPEED_RANGES[caption_class]
    kinds, probabilities = zip(*SEGMENT_PROBABILITIES.items())
    start, index = 0, 0
    while start < T:
        length = int(rng.integers(SEGMENT_FRAMES[0], SEGMENT_FRAMES[1] + 1))
        stop = min(T, start + length)
        kind = rng.choice(kinds, p=probabilities)
        segment[start:stop] = index
        if kind == "stop":
            if caption_class != "walk backward" and rng.random() < IN_PLACE_PROBABILITY:
                in_place[start:stop] = np.radians(rng.uniform(*IN_PLACE_DEG)) * rng.choice([-1.0, 1.0])
        else:
            speed[start:stop] = rng.uniform(low, high)
            if kind == "curve":
                turn_rate[start:stop] = np.radians(rng.uniform(*TURN_RATE_DEG)) * rng.choice([-1.0, 1.0])
        start, index = stop, index + 1
    return speed, turn_rate, in_place, segment


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def generate_paths(num_paths, T, seed):
    """{'path' [N, T, 2], 'facing' [N, T] (psi), 'caption_class' [N] (index into CAPTION_CLASSES)}."""
    rng = np.random.default_rng(seed)
    classes = rng.choice(len(CAPTION_CLASSES), size=num_paths, p=CLASS_PROBABILITIES)
    targets = [_segment_targets(rng, T, CAPTION_CLASSES[c]) for c in classes]
    target_speed, target_turn, in_place, segment = (np.stack(parts) for parts in zip(*targets))

    travel = rng.uniform(-np.pi, np.pi, num_paths)
    speed = np.where(rng.random(num_paths) < 0.5, 0.0, target_speed[:, 0])
    turn_rate = np.zeros(num_paths)
    position = np.zeros((num_paths, 2))
    # In-place turn bookkeeping: the frame the character came to rest in the current stop segment.
    rest_frame = np.full(num_paths, -1)
    turned = np.zeros(num_paths)  # the in-place angle applied so far in the current stop segment
    backward = np.array([CAPTION_CLASSES[c] == "walk backward" for c in classes])

    paths = np.zeros((num_paths, T, 2))
    facing = np.zeros((num_paths, T))
    for t in range(T):
        if t > 0:
            new_segment = segment[:, t] != segment[:, t - 1]
            # A finished in-place turn becomes the new travel direction.
            travel = np.where(new_segment, travel + turned, travel)
            turned = np.where(new_segment, 0.0, turned)
            rest_frame = np.where(new_segment, -1, rest_frame)
        speed = speed + np.clip(target_speed[:, t] - speed, -ACCELERATION, ACCELERATION)
        moving = speed > STOPPED_SPEED
        turn_rate = turn_rate + np.clip(np.where(moving, target_turn[:, t], 0.0) - turn_rate,
                                        -ANGULAR_ACCELERATION, ANGULAR_ACCELERATION)
        travel = travel + np.where(moving, turn_rate / FPS, 0.0)
        # In-place turn: starts once at rest, ends 5 frames before the segment does.
        segment_end = _segment_end(segment, t)
        # Only a turn that has at least MIN_TURN_FRAMES left to run starts (no snap turns).
        resting = (in_place[:, t] != 0) & ~moving & (segment_end - 5 - t >= MIN_TURN_FRAMES)
        rest_frame = np.where(resting & (rest_frame < 0), t, rest_frame)
        duration = np.maximum(segment_end - 5 - rest_frame, 1)
        progress = np.where(rest_frame >= 0, _smoothstep((t - rest_frame) / duration), 0.0)
        turned = in_place[:, t] * progress
        position = position + (speed / FPS)[:, None] * np.stack([np.cos(travel), np.sin(travel)], -1)
        paths[:, t] = position
        facing[:, t] = travel + turned + np.where(backward, np.pi, 0.0)
    paths -= paths[:, :1]
    return {"path": paths.astype(np.float32), "facing": facing.astype(np.float32),
            "caption_class": classes.astype(np.int32)}


def _segment_end(segment, t):
    """Per path, the first frame after the segment that frame t belongs to (T if it is the last)."""
    T = segment.shape[1]
    later = segment[:, t:] != segment[:, t:t + 1]
    return np.where(later.any(axis=1), t + np.argmax(later, axis=1), T)

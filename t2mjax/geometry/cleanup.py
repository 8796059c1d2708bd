"""Foot-contact cleanup after the recompose: pin the stance feet with leg IK (docs/CLEANUP.md).

Axis letters: T frames, J joints (30), C contact channels (4: LeftFoot, LeftToeBase, RightFoot, RightToeBase),
L legs (2: left, right). `cleanup` takes [..., T, 369] features (absolute root layout) with leading batch axes,
is jittable (T and the options are static), has no loop over frames and is differentiable in the features
(the contact spans come from thresholded contacts and carry no gradient).
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from t2mjax.geometry import contact_spans, leg_ik, motion, skeleton

BLEND_FRAMES = 4  # frames over which a pin fades in before a span and out after it
# A span is pinned by how far its foot travels beyond the contact label's speed (motion.CONTACT_SPEED):
# scale = exp(-excess / EXCESS_SCALE), so a span that obeys the label rule is left exactly as it is.
EXCESS_SCALE = 1e-3  # m
MAX_CORRECTION = 0.50  # m: no foot is moved further than this by its pin (longer slides: partly corrected)
MAX_PELVIS_DROP = 0.05  # m: the most the pelvis is lowered to bring a pinned ankle within reach
MOVED = 1e-4  # m: a frame counts as corrected when some joint moved more than this
REACH_TOLERANCE = 1e-3  # m: an ankle short of its target by more than this after the solve is "out of reach"
# A foot joint this high is in the air whatever its contact channel says: the label rule's height
# (motion.CONTACT_HEIGHT) plus a margin, so that labels made by the rule itself are never dropped.
AIRBORNE_HEIGHT = motion.CONTACT_HEIGHT + 0.02  # m
PIN_CHOICES = ("mean", "start")

# The legs are the skeleton's last 8 joints, hip-knee-ankle-toe per leg, in the contact channels' order:
# slicing them (no gathers or scatters) keeps the batched cleanup cheap.
_LEG_NAMES = ("LeftLeg", "LeftShin", "LeftFoot", "LeftToeBase", "RightLeg", "RightShin", "RightFoot", "RightToeBase")
_LEGS = slice(skeleton.JOINT_INDEX[_LEG_NAMES[0]], skeleton.JOINT_INDEX[_LEG_NAMES[0]] + len(_LEG_NAMES))
assert tuple(skeleton.JOINT_NAMES[_LEGS]) == _LEG_NAMES and _LEGS.stop == skeleton.NUM_JOINTS
assert skeleton.FOOT_JOINTS == tuple(skeleton.JOINT_INDEX[name] for name in _LEG_NAMES if "Foot" in name or "Toe" in name)
_ROOT_Y = motion.ROOT.start + 1


class CleanupReport(NamedTuple):
    """Per clip [...]: what the cleanup did and where its rule could not hold (arrays; they pass through jit)."""

    frames_corrected: jnp.ndarray  # int32: valid frames where some joint moved more than MOVED
    contacts_dropped: jnp.ndarray  # int32: (frame, channel) pairs in contact with the foot joint in the air
    max_foot_correction_m: jnp.ndarray  # largest displacement of a foot joint (m)
    max_pelvis_drop_m: jnp.ndarray  # largest pelvis lowering (m)
    no_contacts: jnp.ndarray  # bool: no contact predicted on any valid frame, nothing pinned
    all_frames_in_contact: jnp.ndarray  # bool: some channel is in contact on every valid frame
    out_of_reach: jnp.ndarray  # bool: some ankle target stayed beyond the leg's reach
    correction_capped: jnp.ndarray  # bool: some span slid further than MAX_CORRECTION; partly corrected
    single_frame: jnp.ndarray  # bool: T = 1, returned unchanged


def _valid_velocity(positions, valid_len, fps):
    """fps x (p[t+1] - p[t]) [..., T, J, 3]; from the last valid frame on, the last valid step (0 when
    valid_len < 2): the rule of warp.place, so the valid part stays a clip of its own."""
    forward = motion.joint_velocities(positions, fps)
    frame = jnp.arange(positions.shape[-3])
    last_step = jnp.clip(valid_len - 2, 0, positions.shape[-3] - 1)[..., None, None, None]
    copied = jnp.take_along_axis(forward, last_step, axis=-3)
    velocity = jnp.where((frame < valid_len[..., None] - 1)[..., None, None], forward, copied)
    return jnp.where((valid_len >= 2)[..., None, None, None], velocity, 0.0)


def _pin_corrections(feet_CT3, speed_CT, contact_CT, valid_len, pin, blend_frames, fps):
    """Displacement [..., C, T, 3] that pins each foot joint over its spans, its weight [..., C, T] (1 in a span,
    fading outside) and whether a span's correction was capped [...]."""
    runs = contact_spans.find_runs(*contact_spans.velocity_support(contact_CT, valid_len[..., None]))
    # A run's first frame is a contact frame, except the frame added before a one-frame span at the very end.
    first_contact = jnp.where(jnp.take_along_axis(contact_CT, jnp.clip(runs.start, 0), axis=-1),
                              runs.start, runs.start + 1)
    first = contact_spans.gather_frames(feet_CT3, first_contact)
    in_contact = contact_CT[..., None].astype(feet_CT3.dtype)
    excess = jnp.where(contact_CT, jnp.maximum(speed_CT - motion.CONTACT_SPEED, 0.0) / fps, 0.0)
    # One segmented sum for all three; offsets from the span's first frame keep the float32 sums small.
    sums = contact_spans.run_sum(jnp.concatenate([in_contact, (feet_CT3 - first) * in_contact, excess[..., None]],
                                                 axis=-1), runs)
    count, offset_sum, travelled_beyond = sums[..., :1], sums[..., 1:4], sums[..., 4]
    # The mean is over the contact frames only: the frame after a span is pinned too, but the foot may lift there.
    target = first + offset_sum / jnp.maximum(count, 1.0) if pin == "mean" else first
    offset = feet_CT3 - target
    largest_offset = contact_spans.run_max(leg_ik.norm(offset)[..., None], runs)[..., 0]
    scale = jnp.exp(-travelled_beyond / EXCESS_SCALE)
    floor = 1.0 - MAX_CORRECTION / jnp.maximum(largest_offset, MAX_CORRECTION)
    capped = jnp.any(runs.inside & (scale < floor), axis=(-2, -1))
    scale = jnp.maximum(scale, floor)
    correction = jnp.where(runs.inside[..., None], (scale - 1.0)[..., None] * offset, 0.0)
    correction, weight = contact_spans.blend_from_runs(correction, runs, blend_frames)
    valid = jnp.arange(feet_CT3.shape[-2]) < valid_len[..., None, None]
    return correction * valid[..., None], weight * valid, capped


def _hold_and_smooth(drop_T, radius):
    """A running max over +-radius frames, then a triangular mean over the same window: the result is at
    least the input at every frame and has no steps."""
    if radius == 0:
        return drop_T
    frames = drop_T.shape[-1]
    padded = jnp.concatenate([jnp.repeat(drop_T[..., :1], radius, -1), drop_T,
                              jnp.repeat(drop_T[..., -1:], radius, -1)], axis=-1)
    window = jnp.stack([padded[..., k:k + frames] for k in range(2 * radius + 1)], axis=-1)
    held = jnp.max(window, axis=-1)
    padded = jnp.concatenate([jnp.repeat(held[..., :1], radius, -1), held,
                              jnp.repeat(held[..., -1:], radius, -1)], axis=-1)
    window = jnp.stack([padded[..., k:k + frames] for k in range(2 * radius + 1)], axis=-1)
    weights = np.array([radius + 1 - abs(k - radius) for k in range(2 * radius + 1)], np.float64)
    return window @ jnp.asarray(weights / weights.sum(), drop_T.dtype)


def _check_inputs(features, contacts, valid_len, pin, blend_frames):
    features = jnp.asarray(features)
    if features.ndim < 2 or features.shape[-1] != motion.NUM_FEATURES:
        raise ValueError(f"features: expected shape [..., T, {motion.NUM_FEATURES}], got {features.shape}")
    lead, frames = features.shape[:-2], features.shape[-2]
    if contacts is None:
        contacts = motion.contacts(features)
    contacts = jnp.asarray(contacts)
    if contacts.shape != features.shape[:-1] + (4,):
        raise ValueError(f"contacts: expected shape {features.shape[:-1] + (4,)} (the 4 foot channels of every "
                         f"frame), got {contacts.shape}")
    if valid_len is None:
        valid_len = jnp.full(lead, frames, jnp.int32)
    valid_len = jnp.asarray(valid_len)
    if not jnp.issubdtype(valid_len.dtype, jnp.integer) or valid_len.shape != lead:
        raise ValueError(f"valid_len: expected integers of shape {lead} (one per clip), got "
                         f"{valid_len.dtype} {valid_len.shape}")
    if pin not in PIN_CHOICES:
        raise ValueError(f"pin: must be one of {PIN_CHOICES}, got {pin!r}")
    if not (isinstance(blend_frames, int) and blend_frames >= 0):
        raise ValueError(f"blend_frames: must be an int >= 0, got {blend_frames!r}")
    return features, contacts > 0.5, jnp.clip(valid_len, 1, frames).astype(jnp.int32)


def _single_frame_report(lead, dtype):
    zero, no = jnp.zeros(lead, dtype), jnp.zeros(lead, bool)
    none = jnp.zeros(lead, jnp.int32)
    return CleanupReport(none, none, zero, zero, no, no, no, no, jnp.ones(lead, bool))


def cleanup(features, contacts=None, valid_len=None, *, pin="mean", blend_frames=BLEND_FRAMES, fps=30.0):
    """Pin the stance feet of recomposed clips. Returns (features [..., T, 369], CleanupReport).

    features [..., T, 369] (absolute root layout); contacts [..., T, 4] (default: the features' own channels;
    thresholded at 0.5); valid_len [...] int (default T): frames from valid_len on are ignored and come back
    as copies of the last valid frame, as warp.recompose leaves them. pin: "mean" (each span's mean foot
    position, the default) or "start" (where the span starts). Only the legs (rotations of hip, knee, ankle
    and toe joints, their positions), the pelvis height and the velocities change; root x, z, heading and
    contacts are returned as they came, except that a contact on a frame where its foot joint is above
    AIRBORNE_HEIGHT is dropped (set to 0): a foot in the air is not pinned, and the output says so.
    """
    features, contact_TC, valid_len = _check_inputs(features, contacts, valid_len, pin, blend_frames)
    lead, frames, dtype = features.shape[:-2], features.shape[-2], features.dtype
    if frames == 1:
        return features, _single_frame_report(lead, dtype)
    frame = jnp.arange(frames)
    valid_T = frame < valid_len[..., None]
    contact_TC = contact_TC & valid_T[..., None]

    joints = motion.features_to_joints(features)
    legs = joints[..., _LEGS, :].reshape(lead + (frames, 2, 4, 3))  # [..., T, L, (hip, knee, ankle, toe), 3]
    feet = legs[..., 2:, :].reshape(lead + (frames, 4, 3))  # the contact channels' joints, in their order
    predicted_TC = contact_TC
    airborne_TC = predicted_TC & (feet[..., 1] >= AIRBORNE_HEIGHT)
    contact_TC = predicted_TC & ~airborne_TC
    speed = leg_ik.norm(_valid_velocity(feet, valid_len, fps))
    correction, weight, capped = _pin_corrections(
        jnp.moveaxis(feet, -2, -3), jnp.moveaxis(speed, -1, -2), jnp.moveaxis(contact_TC, -1, -2),
        valid_len, pin, blend_frames, fps)
    correction = jnp.moveaxis(correction, -3, -2).reshape(lead + (frames, 2, 2, 3))  # [..., T, L, (ankle, toe), 3]
    weight = jnp.moveaxis(weight, -2, -1).reshape(lead + (frames, 2, 2, 1))

    # An ankle or toe without a pin of its own follows the other one rigidly.
    ankle_shift, toe_shift = correction[..., 0, :], correction[..., 1, :]
    ankle_weight, toe_weight = weight[..., 0, :], weight[..., 1, :]
    hip, knee, ankle, toe = (legs[..., part, :] for part in range(4))  # [..., T, L, 3]
    ankle_target = ankle + ankle_shift + (1.0 - ankle_weight) * toe_shift
    toe_target = toe + toe_shift + (1.0 - toe_weight) * ankle_shift

    needed = jnp.max(leg_ik.drop_to_reach(hip, ankle_target, leg_ik.leg_reach(hip, knee, ankle)), axis=-1)
    drop = jnp.minimum(_hold_and_smooth(jnp.where(valid_T, needed, 0.0), blend_frames), MAX_PELVIS_DROP)
    down = drop[..., None, None] * jnp.array([0.0, 1.0, 0.0], dtype)  # [..., T, 1, 3]
    bend_hint = leg_ik.unit(hip[..., 0, :] - hip[..., 1, :])[..., None, :]  # the character's left: knees bend forward
    positions, deltas, shortfall = leg_ik.solve_leg(
        hip - down, knee - down, ankle - down, toe - down, ankle_target, toe_target, bend_hint)
    # Legs with no pin nearby and no pelvis drop keep their exact input (no round-off from the solve).
    active = ((ankle_weight + toe_weight)[..., 0] > 0) | (drop > 0)[..., None]  # [..., T, L]
    positions = [jnp.where(active[..., None], new, old - down) for new, old in zip(positions, (knee, ankle, toe))]
    identity = jnp.eye(3, dtype=dtype)
    thigh, shin, foot = (jnp.where(active[..., None, None], delta, identity) for delta in deltas)

    new_legs = jnp.stack([hip - down, *positions], axis=-2).reshape(lead + (frames, 8, 3))
    new_joints = jnp.concatenate([joints[..., :_LEGS.start, :] - down, new_legs], axis=-2)
    moved = new_joints - joints
    rot6d = features[..., motion.ROT6D].reshape(lead + (frames, skeleton.NUM_JOINTS, 2, 3))
    leg_deltas = jnp.stack([thigh, shin, foot, foot], axis=-3)  # [..., T, L, 4, 3, 3]; the toe turns with the foot
    # Turning the raw 6D columns is exact: the 6D -> matrix map commutes with rotations.
    leg_rot6d = jnp.einsum("...kij,...kcj->...kci", leg_deltas,
                           rot6d[..., _LEGS, :, :].reshape(lead + (frames, 2, 4, 2, 3)))
    rot6d = jnp.concatenate([rot6d[..., :_LEGS.start, :, :], leg_rot6d.reshape(lead + (frames, 8, 2, 3))], axis=-3)
    velocity_change = _valid_velocity(moved, valid_len, fps)

    flat = lambda array: array.reshape(lead + (frames, -1))  # noqa: E731
    out = jnp.concatenate([
        features[..., :_ROOT_Y], features[..., _ROOT_Y:_ROOT_Y + 1] - drop[..., None],
        features[..., _ROOT_Y + 1:motion.LOCAL_POSITIONS.start],
        features[..., motion.LOCAL_POSITIONS] + flat(moved),
        flat(rot6d),
        features[..., motion.VELOCITIES] + flat(velocity_change),
        jnp.where(airborne_TC, jnp.zeros((), dtype), features[..., motion.CONTACTS]),
    ], axis=-1)
    last_valid = jnp.take_along_axis(out, (valid_len - 1)[..., None, None], axis=-2)
    out = jnp.where(valid_T[..., None], out, last_valid)
    out = jnp.where((valid_len < 2)[..., None, None], features[..., :1, :], out)  # one valid frame: held as is

    foot_moved = leg_ik.norm(moved[..., _LEGS, :].reshape(lead + (frames, 2, 4, 3))[..., 2:, :])  # [..., T, L, 2]
    any_moved = jnp.max(jnp.abs(moved), axis=(-2, -1)) > MOVED
    in_contact_everywhere = jnp.all(contact_TC | ~valid_T[..., None], axis=-2)
    report = CleanupReport(
        frames_corrected=jnp.sum(any_moved & valid_T, axis=-1).astype(jnp.int32),
        contacts_dropped=jnp.sum(airborne_TC, axis=(-2, -1)).astype(jnp.int32),
        max_foot_correction_m=jnp.max(jnp.where(valid_T[..., None, None], foot_moved, 0.0), axis=(-3, -2, -1)),
        max_pelvis_drop_m=jnp.max(jnp.where(valid_T, drop, 0.0), axis=-1),
        no_contacts=~jnp.any(predicted_TC, axis=(-2, -1)),
        all_frames_in_contact=jnp.any(in_contact_everywhere, axis=-1) & (valid_len >= 2),
        out_of_reach=jnp.any((shortfall > REACH_TOLERANCE) & valid_T[..., None], axis=(-2, -1)),
        correction_capped=capped,
        single_frame=valid_len < 2,
    )
    return out, report


_MESSAGES = {
    "no_contacts": "foot cleanup: no foot contact predicted on any frame; nothing was pinned",
    "all_frames_in_contact": "foot cleanup: a foot channel is in contact on every frame, so its stance phases "
                             "cannot be told apart; it was treated as one span (pinned only where it breaks the "
                             "contact speed rule)",
    "out_of_reach": "foot cleanup: a pinned ankle stayed out of the leg's reach (the pelvis drop is capped at "
                    f"{MAX_PELVIS_DROP * 100:.0f} cm); the foot still slides there",
    "correction_capped": f"foot cleanup: a foot slid more than {MAX_CORRECTION * 100:.0f} cm in one contact span; "
                         "it was only partly pinned",
    "single_frame": "foot cleanup: the clip has a single frame; returned unchanged",
}


def report_messages(report):
    """Host side: the report of one clip -> a list of messages for its metadata (a summary line, then one line
    per warning). A batched report gives nested lists over its leading axes."""
    fields = {name: np.asarray(value) for name, value in report._asdict().items()}
    if fields["frames_corrected"].ndim > 0:
        return [report_messages(CleanupReport(**{name: value[i] for name, value in fields.items()}))
                for i in range(fields["frames_corrected"].shape[0])]
    messages = [f"foot cleanup: {int(fields['frames_corrected'])} frames corrected, largest foot correction "
                f"{float(fields['max_foot_correction_m']) * 100:.1f} cm, pelvis lowered by at most "
                f"{float(fields['max_pelvis_drop_m']) * 100:.1f} cm"]
    if int(fields["contacts_dropped"]):
        messages.append(f"foot cleanup: {int(fields['contacts_dropped'])} foot contacts dropped (frame x channel): "
                        f"the foot joint was {AIRBORNE_HEIGHT * 100:.0f} cm or more above the ground")
    messages += [text for name, text in _MESSAGES.items() if bool(fields[name])]
    return messages

"""Foot-contact cleanup (t2mjax.geometry.cleanup) on the shared clips: identity, skate removed, degenerate inputs.

Every clip is cut to its first CLIP_FRAMES frames so that one batch of 44 clips (8 shared clips, their 32
skating recompositions, 4 degenerate cases) compiles once.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import cleanup, metrics, motion, skeleton
from tests.conftest import CLIP_NAMES
from tests.reference import foot_metrics_np
from tests.reference.cleanup_np import pinned_positions
from tests.skate_cases import bone_lengths, load_clips, skating_cases

CLIP_FRAMES = 121
WALKING = CLIP_NAMES.index("02_multi_text_prompt")
run_cleanup = jax.jit(cleanup.cleanup, static_argnames=("pin", "blend_frames", "fps"))


def _degenerate_cases(clips, skating_features):
    """(features [4, T, 369], valid_len [4], names): no contacts, every frame in contact, an unreachable
    target (a walking clip whose left foot is 'in contact' for 2 s of walking), one valid frame."""
    no_contacts = skating_features[0].copy()
    no_contacts[:, motion.CONTACTS] = 0.0
    all_contact = skating_features[WALKING].copy()
    all_contact[:, motion.CONTACTS] = 1.0
    unreachable = clips[WALKING].copy()
    unreachable[20:80, motion.CONTACTS.start:motion.CONTACTS.start + 2] = 1.0
    one_frame = clips[0].copy()
    cases = np.stack([no_contacts, all_contact, unreachable, one_frame])
    return cases, np.array([CLIP_FRAMES, CLIP_FRAMES, CLIP_FRAMES, 1]), ["no_contacts", "all_contact",
                                                                          "unreachable", "one_frame"]


@pytest.fixture(scope="module")
def batch(examples_dir):
    """Inputs and outputs of one jitted cleanup over every case, as numpy."""
    clips = load_clips(examples_dir, CLIP_NAMES, CLIP_FRAMES)
    skating, skating_len, labels = skating_cases(clips)
    degenerate, degenerate_len, degenerate_names = _degenerate_cases(clips, skating)
    features = np.concatenate([clips, skating, degenerate])
    valid_len = np.concatenate([np.full(len(clips), CLIP_FRAMES), skating_len, degenerate_len]).astype(np.int32)
    out, report = run_cleanup(jnp.asarray(features), valid_len=jnp.asarray(valid_len))
    skating_rows = range(len(clips), len(clips) + len(skating))
    degenerate_rows = dict(zip(degenerate_names, range(len(clips) + len(skating), len(features))))
    return {"features": features, "valid_len": valid_len, "out": np.asarray(out),
            "report": jax.tree.map(np.asarray, report), "clips": range(len(clips)),
            "skating": dict(zip(skating_rows, labels)), "degenerate": degenerate_rows}


def _joints(features):
    """Global joints [..., T, J, 3] of features [..., T, 369] (MOTION_FORMAT.md: local + the root's ground
    point), in numpy: clips of many lengths would compile motion.features_to_joints once per length."""
    local = features[..., motion.LOCAL_POSITIONS].reshape(features.shape[:-1] + (skeleton.NUM_JOINTS, 3))
    ground = features[..., motion.ROOT] * np.array([1.0, 0.0, 1.0], features.dtype)
    return local + ground[..., None, :]


def _foot_figures(features):
    """(foot skate m/s, contact consistency) of one clip [T, 369], by the numpy definitions."""
    joints, contacts = _joints(features), features[:, motion.CONTACTS]
    return foot_metrics_np.foot_skate(joints, contacts), foot_metrics_np.contact_consistency(joints, contacts)


@pytest.mark.slow
def test_numpy_foot_metrics_agree_with_t2mjax_metrics(batch):
    for row in (0, *list(batch["skating"])[:2]):
        features = jnp.asarray(batch["features"][row])
        joints, contacts = motion.features_to_joints(features), motion.contacts(features)
        expected = (float(metrics.foot_skate(joints, contacts)), float(metrics.contact_consistency(joints, contacts)))
        np.testing.assert_allclose(_foot_figures(batch["features"][row]), expected, atol=1e-5)


# ---------------------------------------------------------------- identity


@pytest.mark.slow
def test_clips_that_do_not_skate_come_back_unchanged(batch):
    for row in batch["clips"]:
        before, after = batch["features"][row], batch["out"][row]
        assert np.max(np.abs(_joints(after) - _joints(before))) < 1e-3, CLIP_NAMES[row]
        np.testing.assert_allclose(after[:, :motion.VELOCITIES.start], before[:, :motion.VELOCITIES.start],
                                   atol=1e-4, rtol=0, err_msg=CLIP_NAMES[row])
        assert int(batch["report"].frames_corrected[row]) == 0, CLIP_NAMES[row]
        assert float(batch["report"].max_foot_correction_m[row]) < 1e-4


@pytest.mark.slow
def test_contacts_of_feet_in_the_air_are_dropped_and_not_pinned(batch):
    row = WALKING
    features = batch["features"][row].copy()
    feet = _joints(features)[:, list(skeleton.FOOT_JOINTS)]
    airborne = feet[..., 1] >= cleanup.AIRBORNE_HEIGHT
    assert airborne.sum() > 20  # the walk lifts its feet
    features[:, motion.CONTACTS] = np.where(airborne, 1.0, features[:, motion.CONTACTS])  # swing feet "planted"
    out, report = run_cleanup(jnp.asarray(features[None]))
    out = np.asarray(out[0])
    np.testing.assert_array_equal(out[:, motion.CONTACTS], np.where(airborne, 0.0, features[:, motion.CONTACTS]))
    assert int(report.contacts_dropped[0]) == int(airborne.sum())
    # What is left is the clip's own contacts, which obey the label rule: nothing to pin, nothing moves.
    np.testing.assert_allclose(_joints(out), _joints(features), atol=1e-4)
    messages = cleanup.report_messages(jax.tree.map(lambda x: np.asarray(x)[0], report))
    assert any("contacts dropped" in text for text in messages[1:]), messages
    assert all(int(batch["report"].contacts_dropped[clip]) == 0 for clip in batch["clips"])  # rule-made labels


# ---------------------------------------------------------------- skate removed


@pytest.mark.slow
def test_skate_drops_to_ground_truth_level_without_moving_the_path(batch):
    truth = {row: _foot_figures(batch["features"][row])[0] for row in batch["clips"]}
    truth_mean = np.mean(list(truth.values()))
    by_case = {}
    for row, (clip, factor, facing) in batch["skating"].items():
        length = batch["valid_len"][row]
        before, after = batch["features"][row, :length], batch["out"][row, :length]
        skate_before, _ = _foot_figures(before)
        skate_after, consistency = _foot_figures(after)
        by_case.setdefault((factor, facing), []).append((skate_before, skate_after))
        name = f"{CLIP_NAMES[clip]} x{factor} {facing}"
        assert consistency >= 0.95, (name, consistency)
        assert skate_after <= skate_before + 1e-3, (name, skate_before, skate_after)
        joints_before, joints_after = _joints(before), _joints(after)
        pelvis_shift = joints_after[:, skeleton.PELVIS] - joints_before[:, skeleton.PELVIS]
        assert np.max(np.linalg.norm(pelvis_shift[:, (0, 2)], axis=-1)) < 0.005, name  # the ground path
        assert np.all(pelvis_shift[:, 1] <= 1e-6) and np.all(pelvis_shift[:, 1] >= -cleanup.MAX_PELVIS_DROP - 1e-6)
        assert np.max(np.abs(bone_lengths(joints_after) - bone_lengths(joints_before))) < 1e-3, name
    for (factor, facing), pairs in by_case.items():
        before, after = np.mean(pairs, axis=0)
        print(f"x{factor} {facing}: foot skate {before:.3f} -> {after:.3f} m/s (ground truth {truth_mean:.3f})")
        assert after <= 1.2 * truth_mean, (factor, facing, after, truth_mean)
        assert before > 2 * truth_mean  # the cases do skate before the cleanup


def _bone_mismatch(features, offsets):
    """|(p[j] - p[parent]) - R_global[parent] offset[j]| [T, J - 1]: how far the rotations are from driving
    the positions, bone by bone (the FK convention of t2mjax.geometry.kinematics)."""
    parents = np.array(skeleton.PARENTS)
    joints = _joints(features)
    rotations = np.asarray(motion.global_rotations(jnp.asarray(features)))
    driven = np.einsum("tjab,jb->tja", rotations[:, parents[1:]], offsets[1:])
    return np.linalg.norm(joints[:, 1:] - joints[:, parents[1:]] - driven, axis=-1)


@pytest.mark.slow
def test_rotations_still_drive_the_positions(batch, examples_dir):
    offsets = skeleton.bone_offsets(np.load(examples_dir / "somaskel30_rest_joints.npy"))
    for row in batch["skating"]:
        before, after = batch["features"][row], batch["out"][row]
        # Resampled clips carry a few mm of mismatch already; the cleanup turns bone and rotation together,
        # so each bone's mismatch keeps its size.
        np.testing.assert_allclose(_bone_mismatch(after, offsets), _bone_mismatch(before, offsets), atol=2e-5, rtol=0)
        # Velocities are the valid part's forward differences (its last frame copies the one before).
        length = batch["valid_len"][row]
        steps = np.diff(_joints(after[:length]), axis=0) * 30.0
        velocities = after[:length, motion.VELOCITIES].reshape(length, skeleton.NUM_JOINTS, 3)
        np.testing.assert_allclose(velocities, np.concatenate([steps, steps[-1:]]), atol=2e-3, rtol=0)
        # Root x, z, heading and contacts come back exactly as they were.
        for part in (slice(0, 1), slice(2, 5), motion.CONTACTS):
            np.testing.assert_array_equal(after[:, part], before[:, part])


def _check_pins_against_reference(features, out, valid_len, pin):
    """Ankles on their pinned frames, and toes on theirs away from any ankle pin, sit where the numpy
    reference puts them (the legs could reach: no out-of-reach warning)."""
    joints, cleaned = _joints(features), _joints(out)
    contact = features[:, motion.CONTACTS] > 0.5
    checked = 0
    for leg, (ankle, toe) in enumerate(((0, 1), (2, 3))):
        ankle_q = pinned_positions(joints[:, skeleton.FOOT_JOINTS[ankle]], contact[:, ankle], valid_len, pin)
        toe_q = pinned_positions(joints[:, skeleton.FOOT_JOINTS[toe]], contact[:, toe], valid_len, pin)
        ankle_pinned = ~np.isnan(ankle_q[:, 0])
        near_ankle_pin = np.convolve(ankle_pinned, np.ones(2 * cleanup.BLEND_FRAMES + 1), "same") > 0
        toe_alone = ~np.isnan(toe_q[:, 0]) & ~near_ankle_pin
        np.testing.assert_allclose(cleaned[ankle_pinned, skeleton.FOOT_JOINTS[ankle]], ankle_q[ankle_pinned],
                                   atol=1e-3, rtol=0)
        np.testing.assert_allclose(cleaned[toe_alone, skeleton.FOOT_JOINTS[toe]], toe_q[toe_alone], atol=1e-3, rtol=0)
        checked += ankle_pinned.sum() + toe_alone.sum()
    return checked


@pytest.mark.slow
def test_pins_match_the_numpy_reference(batch):
    checked = 0
    for row in batch["skating"]:
        if not batch["report"].out_of_reach[row]:
            length = batch["valid_len"][row]
            checked += _check_pins_against_reference(batch["features"][row], batch["out"][row], length, "mean")
    assert checked > 1000


@pytest.mark.slow
def test_pin_at_span_start_matches_the_numpy_reference(batch):
    rows = [row for row, (_, factor, facing) in batch["skating"].items() if factor == 1.5 and facing == "follow"]
    out, report = run_cleanup(jnp.asarray(batch["features"][rows]), valid_len=jnp.asarray(batch["valid_len"][rows]),
                              pin="start")
    checked = 0
    for index, row in enumerate(rows):
        if not report.out_of_reach[index]:
            checked += _check_pins_against_reference(batch["features"][row], np.asarray(out[index]),
                                                     batch["valid_len"][row], "start")
    assert checked > 200


@pytest.mark.slow
def test_held_tail_stays_a_copy_of_the_last_valid_frame(batch):
    shortened = [row for row in batch["skating"] if batch["valid_len"][row] < CLIP_FRAMES]
    assert shortened
    for row in shortened:
        length = batch["valid_len"][row]
        tail = batch["out"][row, length:]
        np.testing.assert_array_equal(tail, np.broadcast_to(batch["out"][row, length - 1], tail.shape))


@pytest.mark.slow
def test_batched_equals_per_clip(batch):
    rows = [0, *list(batch["skating"])[::13], batch["degenerate"]["unreachable"]]
    for row in rows:
        single, report = run_cleanup(jnp.asarray(batch["features"][row]), valid_len=jnp.asarray(batch["valid_len"][row]))
        single, expected = np.asarray(single), batch["out"][row]
        positions = slice(0, motion.VELOCITIES.start)
        np.testing.assert_allclose(single[:, positions], expected[:, positions], atol=1e-5, rtol=0)
        # Velocities are 30 x position differences: 30 x the positions' round-off.
        np.testing.assert_allclose(single[:, motion.VELOCITIES], expected[:, motion.VELOCITIES], atol=1e-3, rtol=0)
        np.testing.assert_array_equal(single[:, motion.CONTACTS], expected[:, motion.CONTACTS])
        assert int(report.frames_corrected) == int(batch["report"].frames_corrected[row])


# ---------------------------------------------------------------- degenerate inputs


@pytest.mark.slow
def test_degenerate_inputs_give_finite_output_and_say_why(batch):
    report, rows = batch["report"], batch["degenerate"]
    for name, row in rows.items():
        assert np.all(np.isfinite(batch["out"][row])), name
    no_contacts = rows["no_contacts"]
    np.testing.assert_array_equal(batch["out"][no_contacts], batch["features"][no_contacts])
    assert report.no_contacts[no_contacts] and int(report.frames_corrected[no_contacts]) == 0
    assert report.all_frames_in_contact[rows["all_contact"]]
    assert report.out_of_reach[rows["unreachable"]] and report.correction_capped[rows["unreachable"]]
    assert report.single_frame[rows["one_frame"]]
    one_frame = rows["one_frame"]
    np.testing.assert_array_equal(batch["out"][one_frame], np.broadcast_to(batch["features"][one_frame, 0],
                                                                           batch["out"][one_frame].shape))
    unreachable = rows["unreachable"]
    joints_before, joints_after = _joints(batch["features"][unreachable]), _joints(batch["out"][unreachable])
    assert np.max(np.abs(bone_lengths(joints_after) - bone_lengths(joints_before))) < 1e-3
    assert 0 < float(report.max_pelvis_drop_m[unreachable]) <= cleanup.MAX_PELVIS_DROP + 1e-6
    flags = {"no_contacts": "no foot contact", "all_contact": "on every frame", "unreachable": "out of the leg's reach",
             "one_frame": "single frame"}
    messages = cleanup.report_messages(jax.tree.map(lambda x: x[np.array(list(rows.values()))], report))
    for (name, text), clip_messages in zip(flags.items(), messages):
        assert clip_messages[0].startswith("foot cleanup: ")
        assert any(text in message for message in clip_messages[1:]), (name, clip_messages)
    standing = CLIP_NAMES.index("04_ee_constraint")  # picks up an object: both feet planted throughout
    for row in batch["clips"]:  # the shared clips raise no warning but that one
        warnings = cleanup.report_messages(jax.tree.map(lambda x: x[row], report))[1:]
        assert len(warnings) == (row == standing) and all("on every frame" in text for text in warnings), warnings


def test_a_single_frame_clip_comes_back_unchanged():
    features = jnp.asarray(np.random.default_rng(0).normal(size=(2, 1, motion.NUM_FEATURES)), jnp.float32)
    out, report = run_cleanup(features)
    np.testing.assert_array_equal(out, features)
    assert report.single_frame.tolist() == [True, True]
    assert any("single frame" in text for text in cleanup.report_messages(report)[0])


@pytest.mark.slow
def test_bad_inputs_name_the_field():
    features = jnp.zeros((10, motion.NUM_FEATURES))
    with pytest.raises(ValueError, match="features"):
        cleanup.cleanup(jnp.zeros((10, 368)))
    with pytest.raises(ValueError, match="contacts"):
        cleanup.cleanup(features, contacts=jnp.zeros((10, 3)))
    with pytest.raises(ValueError, match="valid_len"):
        cleanup.cleanup(features, valid_len=jnp.array([5]))
    with pytest.raises(ValueError, match="valid_len"):
        cleanup.cleanup(features, valid_len=jnp.array(5.0))
    with pytest.raises(ValueError, match="pin"):
        cleanup.cleanup(features, pin="end")
    with pytest.raises(ValueError, match="blend_frames"):
        cleanup.cleanup(features, blend_frames=-1)

"""runtime/refine_clips without an engine: the clip fields refine needs, each refusal naming the clip and field,
and the report it writes into a clip's notes."""

import types

import numpy as np
import pytest

from t2mjax.runtime import refine_clips


def _clip(frames=10, **changes):
    fields = dict(features=np.zeros((frames, 369)), path=np.zeros((frames, 2)), head=np.zeros(frames),
                  delta=np.zeros(frames), tau=np.arange(frames, dtype=np.float32), tokens=np.array([1, 2, 3]),
                  valid_len=frames)
    return types.SimpleNamespace(**{**fields, **changes})


@pytest.mark.parametrize("clip, message", [
    (_clip(tau=None), r"clips\[1\]: has no tau"),
    (_clip(frames=12), r"clips\[1\]: 12 frames; refine takes 1 to the bundle's max_frames = 11"),
    (_clip(head=np.zeros(9)), r"clips\[1\].head: 9 frames, the clip has 10"),
    (_clip(tokens=np.array([], np.int32)), r"clips\[1\].tokens: empty"),
    (_clip(valid_len=0), r"clips\[1\].valid_len: 0 is not in \[1, 10\]"),
])
def test_each_missing_or_inconsistent_field_is_named(clip, message):
    with pytest.raises(ValueError, match=message):
        refine_clips.check_clips([_clip(), clip], max_frames=11)


def test_good_clips_pass_and_none_is_refused():
    clips = [_clip(), _clip(frames=11)]
    assert refine_clips.check_clips(iter(clips), max_frames=11) == clips
    with pytest.raises(ValueError, match="clips: need at least one clip"):
        refine_clips.check_clips([], max_frames=11)


def test_the_report_gives_the_weighted_loss_and_every_objective():
    objectives = [types.SimpleNamespace(name="skate", weight=2.0, unit="m/s"),
                  types.SimpleNamespace(name="jerk", weight=0.5, unit="")]
    lines = refine_clips.report_lines(objectives, np.array([1.0, 4.0]), np.array([0.5, 2.0]), 7, 50)
    assert lines == ("refine: 50 steps, kept step 7; weighted loss 4 -> 2", "refine skate: 1 -> 0.5 m/s",
                     "refine jerk: 4 -> 2")

"""The demo's refine (DemoEngine.refine, behind the "refine" button) on the tiny bundle: the last engine segment
refined, its report in the notes, frames before the segment kept; a free clip is refused with the reason."""

import numpy as np
import pytest

from t2mjax.demo import session
from t2mjax.runtime.engine import Engine


@pytest.fixture(scope="module")
def demo(tiny_bundle):
    return session.DemoEngine(Engine.load(tiny_bundle["bundle"]), synthetic=True)


@pytest.mark.slow
def test_refine_replaces_the_last_segment_and_reports(demo):
    rows = np.array([[0, 0.0, 0.0], [40, 0.5, 1.5], [63, 0.0, 3.0]])
    clip = demo.generate("A person walks.", rows, 64, seed=0)
    refined = demo.refine(clip, steps=10)
    assert refined.num_frames == clip.num_frames and refined.valid_len == clip.valid_len
    np.testing.assert_array_equal(refined.waypoints, clip.waypoints)
    assert refined.segments == clip.segments and np.isfinite(refined.joints).all()
    assert any(note.startswith("refine: 10 steps") for note in refined.notes)
    assert any(note.startswith("refine foot_skate: ") for note in refined.notes)
    np.testing.assert_allclose(refined.path, refined.engine_clip.path, atol=0)


@pytest.mark.slow
def test_a_free_clip_has_nothing_to_refine(demo):
    free = demo.generate("A person walks.", np.zeros((0, 3)), 32, seed=0, free=True)
    with pytest.raises(ValueError, match="free segment"):
        demo.refine(free)

"""No recompilation across the cases of a bucket: after one evaluation, a second one with other clips, captions,
modes, seeds, window starts and waypoint counts, in the same bucket, compiles nothing
(compilations counted through jax.monitoring, as in tests/test_compile_count.py)."""

import jax
import numpy as np
import pytest

from t2mjax.evaluation import batches
from t2mjax.evaluation import cases as cases_io
from t2mjax.evaluation import runner
from tests import compile_events
from tests.eval_helpers import clip_dataset, tiny_controller_dir

# Slow tier: a compile-count test.
pytestmark = pytest.mark.slow

FRAMES = 64
SYSTEMS = ["gt", "recompose-gt", "controller", "naive"]


@pytest.fixture(scope="module")
def setup(examples_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("eval_compile")
    dataset = clip_dataset(examples_dir, ["01_single_text_prompt", "03_full_body_keyframes", "07_mixed_constraints"],
                           root / "ds")
    controller = runner.load_controller(tiny_controller_dir(root / "controller", max_frames=FRAMES))
    return dataset, controller


@pytest.fixture()
def events():
    with compile_events.listening(compile_events.CompileCount(active=False)) as counter:
        yield counter


def _cases(dataset, clips, modes, seed):
    return [case for case in cases_io.build_cases(dataset, modes=modes, seeds=[seed], max_frames=FRAMES)
            if case.clip in clips]


def test_a_second_set_of_cases_in_the_same_bucket_compiles_nothing(setup, events):
    dataset, controller = setup
    first = _cases(dataset, ["01_single_text_prompt", "03_full_body_keyframes"],
                   ["single_keyframe", "sparse_trajectory"], 0)
    second = _cases(dataset, ["03_full_body_keyframes", "07_mixed_constraints"], ["multi_keyframe", "full_trajectory"],
                    3)
    assert len(first) == len(second) == 4
    assert {case.caption for case in first} != {case.caption for case in second}
    assert sorted(case.constrained_frames for case in first) != sorted(case.constrained_frames for case in second)
    shapes = [[(chunk.frames, chunk.rows) for chunk in batches.plan_chunks(cases, FRAMES, 4)]
              for cases in (first, second)]
    assert shapes[0] == shapes[1] == [(FRAMES, 4)]

    warm = runner.evaluate(first, dataset, SYSTEMS, controller=controller, cleanup=True, batch_size=4,
                           bucket_limit=FRAMES, progress=False)
    # The listener is live: a function never seen before compiles once and is counted.
    events.active = True
    jax.jit(lambda x: x * 5 - 2)(np.arange(11)).block_until_ready()
    events.active = False
    assert events.count >= 1

    events.count, events.active = 0, True
    result = runner.evaluate(second, dataset, SYSTEMS, controller=controller, cleanup=True, batch_size=4,
                             bucket_limit=FRAMES, progress=False)
    events.active = False
    assert events.count == 0, f"{events.count} compilations for a second set of cases in the same bucket"
    assert len(result.records) == len(warm.records) == len(SYSTEMS) * 2 * 4
    assert {record["id"] for record in result.records} == {case.id for case in second}

"""runtime/batch_processes: the plan process 0 broadcasts, as codes and back; what every process must agree on."""

import pathlib

import numpy as np

from t2mjax.geometry import constraints
from t2mjax.runtime import batch_processes, outputs


def _jobs(count):
    return [{"name": f"job{i}", "caption": "a person walks", "frames": 40 + i, "seed": i,
             "waypoints": constraints.parse_waypoints(f"0,0,0;39,{i},1")} for i in range(count)]


def test_a_plan_survives_its_codes():
    jobs = _jobs(6)
    plan = ([jobs[0], jobs[3]], [jobs[1]], [jobs[2], jobs[5]], [("job4", "its npz was made by another job")])
    codes = batch_processes.encode_plan(jobs, plan)
    assert codes.dtype == np.int32 and codes[0] == batch_processes.PLANNED
    assert list(codes[1:]) == [batch_processes.GENERATE, batch_processes.RENDER, batch_processes.COMPLETE,
                               batch_processes.GENERATE, batch_processes.FAILED, batch_processes.COMPLETE]
    to_generate, to_render = batch_processes.decode_plan(jobs, codes)
    assert [job["name"] for job in to_generate] == ["job0", "job3"]
    assert [job["name"] for job in to_render] == ["job1"]


def test_the_run_digest_changes_with_every_job_and_option():
    jobs = _jobs(3)
    base = dict(out_dir=pathlib.Path("out"), bundle="b" * 64, batch_size=8, mp4=False, bvh=False, force=False,
                cleanup=True)

    def digest_of(job_list, **changes):
        return batch_processes.run_digest(job_list, outputs.BatchSettings(**dict(base, **changes)))

    digest = digest_of(jobs)
    assert digest.dtype == np.int32 and np.array_equal(digest, digest_of(_jobs(3)))
    changed = [digest_of(jobs[:2]), digest_of([dict(jobs[0], seed=9)] + jobs[1:]), digest_of(jobs, bundle="c" * 64),
               digest_of(jobs, batch_size=4), digest_of(jobs, mp4=True), digest_of(jobs, cleanup=False),
               digest_of(jobs, view="top")]
    assert all(not np.array_equal(digest, other) for other in changed)
    # Only the progress bar may differ between the processes of one batch.
    assert np.array_equal(digest, digest_of(jobs, progress=False))

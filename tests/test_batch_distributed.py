"""`t2mjax batch` over 2 processes joined with jax.distributed on the loopback (docs/BATCH.md): a 64-job batch
writes the clips a one-process run writes, bit for bit; a process killed mid-run (SIGKILL) has its unfinished
jobs redone by the rerun, and no complete job is rewritten."""

import signal
import time

import pytest

from tests.batch_runs import (batch_command, clips, differing_arrays, finish, free_port, process_flags, share_line,
                              slurm_environments, stamps, start, start_processes, write_jobs)

JOBS, BATCH_SIZE = 64, 2  # 16 chunks a process: a kill after the first chunk lands mid-run


@pytest.fixture(scope="module")
def synthetic_bundle(tmp_path_factory):
    from t2mjax.testing import synthetic

    directory = tmp_path_factory.mktemp("distributed") / "bundle"
    synthetic.build_synthetic_bundle(directory)
    return str(directory)


@pytest.fixture(scope="module")
def jobs_file(tmp_path_factory):
    return write_jobs(tmp_path_factory.mktemp("distributed_jobs") / "jobs.jsonl", JOBS)


@pytest.mark.slow
def test_two_processes_write_the_one_process_clips_and_a_killed_ones_jobs_are_redone(synthetic_bundle, jobs_file,
                                                                                     tmp_path):
    one, two, killed = tmp_path / "one", tmp_path / "two", tmp_path / "killed"
    started = start_processes(jobs_file, synthetic_bundle, two, BATCH_SIZE) + [
        start(batch_command(jobs_file, synthetic_bundle, one, BATCH_SIZE))]
    (code0, err0), (code1, err1), (code_one, err_one) = finish(started)
    assert code0 == code1 == code_one == 0, (err0[-2000:], err1[-2000:], err_one[-2000:])
    assert err0.strip().splitlines()[-1] == f"t2mjax batch: {JOBS} done, 0 skipped (already complete), 0 failed"
    # Both processes ran a share: the shares are whole chunks, dealt in turn.
    assert share_line(err0, 0) == f"t2mjax batch, process 0 of 2: {JOBS // 2} done, 0 failed"
    assert share_line(err1, 1) == f"t2mjax batch, process 1 of 2: {JOBS // 2} done, 0 failed"
    assert len(clips(one)) == JOBS and differing_arrays(two, one) == []

    first = start_processes(jobs_file, synthetic_bundle, killed, BATCH_SIZE)
    while first[1].poll() is None and len(clips(killed)) < BATCH_SIZE:  # a first chunk is written
        time.sleep(0.01)
    first[1].send_signal(signal.SIGKILL)
    (code0, err0), (code1, _) = finish(first)
    assert code1 == -signal.SIGKILL and code0 == 1, err0[-2000:]
    assert "another process of the batch stopped" in err0.strip().splitlines()[-1] and "rerun" in err0
    # Process 0 finished its own share; what is missing is the killed process's.
    assert share_line(err0, 0) == f"t2mjax batch, process 0 of 2: {JOBS // 2} done, 0 failed"
    before = stamps(killed)
    assert JOBS // 2 <= len(before) < JOBS, len(before)

    rerun = finish(start_processes(jobs_file, synthetic_bundle, killed, BATCH_SIZE))
    assert [code for code, _ in rerun] == [0, 0], [err[-2000:] for _, err in rerun]
    assert rerun[0][1].strip().splitlines()[-1] == (f"t2mjax batch: {JOBS - len(before)} done, {len(before)} "
                                                    f"skipped (already complete), 0 failed")
    after = stamps(killed)
    assert {name: after[name] for name in before} == before  # nothing complete was rewritten
    assert differing_arrays(killed, one) == []


@pytest.mark.slow
def test_processes_given_other_jobs_or_another_folder_are_refused_before_any_job(synthetic_bundle, jobs_file,
                                                                                  tmp_path):
    other_jobs = tmp_path / "other.jsonl"
    other_jobs.write_text("\n".join(jobs_file.read_text().splitlines()[:-1]) + "\n")  # one job fewer
    pairs = {}
    process_1_gets = {"jobs": (other_jobs, tmp_path / "jobs_out"), "folder": (jobs_file, tmp_path / "elsewhere")}
    for case, second in process_1_gets.items():
        port = free_port()
        pairs[case] = [start(batch_command(jobs_file, synthetic_bundle, tmp_path / f"{case}_out", BATCH_SIZE,
                                           *process_flags(2, 0, port))),
                       start(batch_command(second[0], synthetic_bundle, second[1], BATCH_SIZE,
                                           *process_flags(2, 1, port)))]
    # --distributed alone: JAX finds the coordinator, the count and the id in srun's variables.
    pairs["slurm"] = [start(batch_command(jobs, synthetic_bundle, tmp_path / "slurm_out", BATCH_SIZE,
                                          "--distributed"), **environment)
                      for jobs, environment in zip((jobs_file, other_jobs), slurm_environments(2))]
    expected = {"slurm": "processes [1] were given other jobs, another bundle or other options than process 0",
                "jobs": "processes [1] were given other jobs, another bundle or other options than process 0",
                "folder": "processes [1] do not see process 0's batch lock there; --out must be one folder that "
                          "every process shares"}
    for case, processes in pairs.items():
        for code, err in finish(processes, timeout=300):
            assert code == 1 and expected[case] in err.strip().splitlines()[-1], err[-2000:]
    assert not list(tmp_path.glob("*/clip*.npz"))  # refused before any job ran


@pytest.mark.parametrize("flags,message", [
    (["--coordinator", "127.0.0.1:29500"], "--coordinator, --num-processes, --process-id go together; missing "
                                           "--num-processes, --process-id"),
    (["--coordinator", "127.0.0.1:29500", "--num-processes", "2", "--process-id", "2"],
     "argument --process-id: must be below --num-processes 2, got 2"),
    (["--coordinator", "node0", "--num-processes", "2", "--process-id", "0"],
     "argument --coordinator: must be HOST:PORT, got 'node0'"),
    (["--coordinator", "node0:70000", "--num-processes", "2", "--process-id", "0"],
     "argument --coordinator: must be an integer in [1, 65535], got '70000'"),
    (["--distributed", "--process-id", "-1"], "argument --process-id: must be an integer >= 0, got -1"),
])
def test_the_process_flags_are_checked_before_anything_runs(flags, message, jobs_file, tmp_path, capsys):
    from t2mjax import cli

    with pytest.raises(SystemExit) as stopped:
        cli.parse_args(["batch", str(jobs_file), "--out", str(tmp_path / "out"), *flags])
    assert stopped.value.code == 2 and message in capsys.readouterr().err


def test_the_three_process_flags_mean_distributed(jobs_file, tmp_path):
    from t2mjax import cli

    base = ["batch", str(jobs_file), "--out", str(tmp_path / "out")]
    assert not cli.parse_args(base).distributed
    args = cli.parse_args(base + ["--coordinator", "[::1]:29500", "--num-processes", "3", "--process-id", "2"])
    assert args.distributed and (args.coordinator, args.num_processes, args.process_id) == ("[::1]:29500", 3, 2)

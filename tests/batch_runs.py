"""`t2mjax batch` runs as subprocesses, one or several joined with jax.distributed on 127.0.0.1, and what their
output folders hold. Used by tests/test_batch_distributed.py and bench/batch_distributed.py."""

import json
import os
import socket
import subprocess
import sys

import numpy as np

from tests.conftest import REPO


def write_jobs(path, count):
    """`count` walking jobs of 40-63 frames with a start and an end waypoint, named clip000, clip001, ..."""
    rng = np.random.default_rng(0)
    lines = []
    for index in range(count):
        frames = int(rng.integers(40, 64))
        end = (frames - 1, float(rng.uniform(-2, 2)), float(rng.uniform(0, 3)))
        lines.append(json.dumps({"caption": f"a person walks, take {index % 7}", "frames": frames, "seed": index,
                                 "waypoints": [[0, 0.0, 0.0], list(end)], "name": f"clip{index:03d}"}))
    path.write_text("\n".join(lines) + "\n")
    return path


def batch_command(jobs, bundle, out, batch_size, *extra):
    command = [sys.executable, "-m", "t2mjax", "batch", str(jobs), "--out", str(out), "--batch-size",
               str(batch_size), *extra]
    return command + (["--bundle", str(bundle)] if bundle is not None else [])


def start(command, **environment):
    return subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, JAX_PLATFORMS="cpu", **environment))


def free_port():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def slurm_environments(count):
    """For each of `count` tasks on this host, the variables srun sets that JAX's SLURM detection reads. JAX takes
    the coordinator's port from the job id (61440 + id % 4096): the id is chosen to give a free one."""
    for job_id in range(os.getpid() % 4096, os.getpid() % 4096 + 4096):
        with socket.socket() as probe:
            try:
                probe.bind(("127.0.0.1", 61440 + job_id % 4096))
            except OSError:
                continue
        return [{"SLURM_JOB_ID": str(job_id), "SLURM_STEP_NODELIST": "localhost", "SLURM_NTASKS": str(count),
                 "SLURM_PROCID": str(index), "SLURM_LOCALID": str(index)} for index in range(count)]
    raise RuntimeError("no free port in JAX's SLURM range 61440-65535")


def process_flags(count, index, port):
    return ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(count), "--process-id", str(index)]


def start_processes(jobs, bundle, out, batch_size, count=2):
    port = free_port()
    return [start(batch_command(jobs, bundle, out, batch_size, *process_flags(count, index, port)))
            for index in range(count)]


def finish(processes, timeout=900):
    """[(returncode, stderr)] of every process; all are killed if one hangs."""
    try:
        return [(process.wait(timeout=timeout), process.communicate()[1]) for process in processes]
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()


def clips(out):
    return sorted(path.name for path in out.glob("clip*.npz"))


def stamps(out):
    """What rewriting a clip changes: its inode (a new file is linked in) and its mtime."""
    return {name: ((out / name).stat().st_ino, (out / name).stat().st_mtime_ns) for name in clips(out)}


def share_line(err, index, count=2):
    """The line a process of a multi-process batch prints about its own share."""
    return next((line for line in err.splitlines() if line.startswith(f"t2mjax batch, process {index} of {count}:")),
                None)


def differing_arrays(out, reference):
    """[(clip, key)] whose bytes or dtype differ between two folders (a clip missing from either: key None)."""
    names = sorted(set(clips(out)) | set(clips(reference)))
    differing = []
    for name in names:
        if not ((out / name).exists() and (reference / name).exists()):
            differing.append((name, None))
            continue
        with np.load(out / name) as got, np.load(reference / name) as want:
            for key in sorted(set(got.files) | set(want.files)):
                if key not in got.files or key not in want.files or got[key].dtype != want[key].dtype or \
                        got[key].tobytes() != want[key].tobytes():
                    differing.append((name, key))
    return differing

"""`t2mjax batch` over several processes joined with jax.distributed, each running its own share of the jobs.

Process 0 (the coordinator) holds the output folder's batch lock for the whole run and makes the plan; every
process receives it, cuts the jobs left to run into the chunks a one-process run makes, and runs every
count-th chunk, writing its clips with the same staged, locked writes. The reports are gathered at the end and
process 0 prints the summary. A clip is therefore the one a one-process run writes, and a rerun plans from the
files alone, whichever process wrote them (docs/BATCH.md).
"""

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import sys

import jax
import numpy as np
from jax.experimental import multihost_utils

from t2mjax.runtime import outputs
from t2mjax.core import sharding, staged_files

# The plan as one int32 per job, broadcast from process 0; REFUSED in the first slot: process 0 could not plan.
GENERATE, RENDER, COMPLETE, FAILED = range(4)
PLANNED, REFUSED = 0, 1
# The processes reach JAX's exit barrier together right after the report gathering; a process that died never
# does, and the survivors should not wait JAX's default 300 s for it.
SHUTDOWN_TIMEOUT_S = 30


@dataclasses.dataclass(frozen=True)
class ProcessShare:
    """Which share of a batch this process runs: every `count`-th chunk, starting at chunk `index`."""
    index: int = 0
    count: int = 1

    @property
    def is_coordinator(self):
        return self.index == 0

    def run(self, *args, **kwargs):
        """outputs.generate_batch_to_files hands a batch of several processes here (run_share), so that outputs
        need not import this module, which imports it."""
        return run_share(self, *args, **kwargs)


def join(coordinator=None, num_processes=None, process_id=None):
    """Join the batch's processes (jax.distributed.initialize; with all three None, JAX's cluster detection:
    SLURM, Open MPI, JAX_COORDINATOR_ADDRESS) and return this process's ProcessShare. Call it before any JAX
    work in the process."""
    try:
        sharding.initialize(coordinator, num_processes, process_id, shutdown_timeout_s=SHUTDOWN_TIMEOUT_S)
    except ValueError as error:  # JAX found no cluster in the environment
        raise ValueError(f"--distributed: {error}; give --coordinator, --num-processes and --process-id") from None
    return ProcessShare(jax.process_index(), jax.process_count())


def exchange(collective, *args):
    """A multihost_utils collective; a process that stopped (killed, its host lost) is one clear error."""
    try:
        return np.asarray(collective(*args))
    except Exception as error:  # the type jax gives a lost peer varies with the transport
        raise ValueError(f"process {jax.process_index()} of {jax.process_count()}: another process of the batch "
                         f"stopped ({str(error).splitlines()[0]}); the clips written are kept: rerun the same "
                         f"command to finish the batch") from None


def exiting_on_error(function):
    """`function` for one process of several: an error is printed and ends the process at once (status 1), since
    JAX's exit barrier would wait for every process of the batch, a dead one too."""
    @functools.wraps(function)
    def run(*args, **kwargs):
        try:
            return function(*args, **kwargs)
        except (ValueError, FileExistsError) as error:
            print(f"t2mjax batch: error: {error}", file=sys.stderr)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(1)
    return run


def run_digest(jobs, settings):
    """What every process of one batch must agree on: the jobs (by fingerprint, which holds the bundle and the
    cleanup option) and the options that shape the outputs (outputs.BatchSettings; not the progress bar)."""
    spec = {"jobs": [[job["name"], settings.fingerprint(job)] for job in jobs],
            "batch_size": settings.batch_size, "mp4": settings.mp4, "bvh": settings.bvh, "force": settings.force,
            "view": settings.view}
    return np.frombuffer(hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).digest(), np.int32)


def encode_plan(jobs, plan):
    """plan_batch's (generate, render, complete, failed) -> [PLANNED, one code per job] (job names are unique)."""
    code_of = {job["name"]: code for code, part in zip((GENERATE, RENDER, COMPLETE), plan[:3]) for job in part}
    return np.asarray([PLANNED] + [code_of.get(job["name"], FAILED) for job in jobs], np.int32)


def broadcast_plan(codes, job_count):
    """Process 0's codes to every process (the others pass None)."""
    sent = np.zeros(job_count + 1, np.int32) if codes is None else codes
    return exchange(multihost_utils.broadcast_one_to_all, sent)


def decode_plan(jobs, codes):
    """The jobs each code names: (to_generate, to_render)."""
    to_generate = [job for job, code in zip(jobs, codes[1:]) if code == GENERATE]
    to_render = [job for job, code in zip(jobs, codes[1:]) if code == RENDER]
    return to_generate, to_render


def gather_reports(report):
    """Every process's BatchReport -> one, on every process: the done and failed jobs of all, process 0's skipped."""
    mine = np.frombuffer(json.dumps(dataclasses.asdict(report)).encode(), np.uint8)
    sizes = exchange(multihost_utils.process_allgather, np.int32(mine.size))
    padded = np.zeros(int(sizes.max()), np.uint8)
    padded[:mine.size] = mine
    gathered = exchange(multihost_utils.process_allgather, padded)
    merged = outputs.BatchReport()
    for index, (row, size) in enumerate(zip(gathered, sizes)):
        part = json.loads(row[:size].tobytes().decode())
        merged.done += part["done"]
        merged.failed += [tuple(item) for item in part["failed"]]
        merged.interrupted |= part["interrupted"]
        if index == 0:
            merged.skipped = part["skipped"]
    return merged


def check_everyone(flag, failure):
    """A collective yes/no: raise ValueError(failure(indices)) on every process unless every process says yes."""
    flags = exchange(multihost_utils.process_allgather, np.int32(bool(flag)))
    refusing = [index for index, value in enumerate(flags) if not value]
    if refusing:
        raise ValueError(failure(refusing))


def run_share(share, bundle_dir, jobs, settings, report):
    """outputs.generate_batch_to_files on one process of several: this process's share of the jobs; returns the
    report of the whole batch (the same on every process)."""
    out_dir = settings.out_dir
    digests = exchange(multihost_utils.process_allgather, run_digest(jobs, settings))
    check_everyone(np.array_equal(digests[share.index], digests[0]),
                   lambda indices: f"processes {indices} were given other jobs, another bundle or other options than "
                                   f"process 0; every process of a batch runs the same command on the same files")
    if not share.is_coordinator:
        report.failed = []  # every process read the same jobs file: process 0 reports its bad lines
    lock_target = out_dir / outputs.BATCH_LOCK_NAME
    with contextlib.ExitStack() as held:
        codes, refusal = None, None
        if share.is_coordinator:
            try:
                held.enter_context(staged_files.output_locks({"--out": lock_target}))
                outputs.report_stale_staging(out_dir)
                plan = outputs.plan_batch(jobs, settings)
            except FileExistsError as error:  # another batch holds the folder
                refusal, codes = error, np.full(len(jobs) + 1, REFUSED, np.int32)
            else:
                codes = encode_plan(jobs, plan)
                report.skipped += [job["name"] for job in plan[2]]
                report.failed += plan[3]
        codes = broadcast_plan(codes, len(jobs))
        if codes[0] == REFUSED:
            raise refusal or FileExistsError(f"--out {out_dir}: process 0 was refused the folder's batch lock "
                                             f"(another batch is writing it now)")
        # Each process plans nothing itself, so it must see the folder process 0 planned from.
        check_everyone(staged_files.lock_path(lock_target).exists(),
                       lambda indices: f"--out {out_dir}: processes {indices} do not see process 0's batch lock "
                                       f"there; --out must be one folder that every process shares")
        to_generate, to_render = decode_plan(jobs, codes)
        if to_generate or to_render:
            outputs.run_jobs(bundle_dir, settings, to_generate, to_render, report, share)
        print(f"t2mjax batch, process {share.index} of {share.count}: {len(report.done)} done, "
              f"{len(report.failed)} failed", file=sys.stderr)
        return gather_reports(report)

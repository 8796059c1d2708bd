"""`t2mjax batch` over 2 jax.distributed processes on 127.0.0.1 against one process, on the same jobs.

Three runs of one jobs file: one process; two processes; two processes with process 1 killed (SIGKILL) once the
first chunk is written, then the same two-process command again. Prints a markdown report: wall times, each
process's share, the arrays that differ from the one-process run (none expected), and which clips the rerun
rewrote (inode or mtime changed; none of those complete before it expected).

    .venv/bin/python -m bench.batch_distributed [--bundle BUNDLE] [--jobs 64] [--batch-size 8] [--work DIR]

Without --bundle the packaged default model runs. The two processes share this machine's cores, so the wall
times say what the bookkeeping costs, not what two hosts would gain.
"""

import argparse
import pathlib
import shutil
import signal
import tempfile
import time

from tests.batch_runs import (batch_command, clips, differing_arrays, finish, share_line, stamps, start,
                              start_processes, write_jobs)


def timed(processes):
    began = time.perf_counter()
    results = finish(processes)
    return results, time.perf_counter() - began


def last_line(err):
    lines = err.strip().splitlines()
    return lines[-1] if lines else ""


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", default=None, help="bundle folder (default: the packaged default model)")
    parser.add_argument("--jobs", type=int, default=64)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--work", default=None, help="scratch folder (default: a temporary one, removed)")
    args = parser.parse_args(argv)
    work = pathlib.Path(args.work or tempfile.mkdtemp(prefix="t2mjax-batch-distributed-"))
    work.mkdir(parents=True, exist_ok=True)
    jobs = write_jobs(work / "jobs.jsonl", args.jobs)
    one, two, killed = work / "one", work / "two", work / "killed"
    for folder in (one, two, killed):
        shutil.rmtree(folder, ignore_errors=True)
    rows = []

    [(code, err)], seconds = timed([start(batch_command(jobs, args.bundle, one, args.batch_size))])
    rows.append(("one process", code, f"{seconds:.1f}", last_line(err)))
    results, seconds = timed(start_processes(jobs, args.bundle, two, args.batch_size))
    rows.append(("two processes", [code for code, _ in results], f"{seconds:.1f}",
                 "; ".join([share_line(err, index) or last_line(err) for index, (_, err) in enumerate(results)]
                           + [last_line(results[0][1])])))
    clean_differing = differing_arrays(two, one)

    first = start_processes(jobs, args.bundle, killed, args.batch_size)
    began = time.perf_counter()
    while first[1].poll() is None and len(clips(killed)) < args.batch_size:
        time.sleep(0.01)
    first[1].send_signal(signal.SIGKILL)
    killed_at = len(clips(killed))
    results = finish(first)
    seconds = time.perf_counter() - began
    rows.append((f"two processes, process 1 killed once {killed_at} clips existed", [code for code, _ in results],
                 f"{seconds:.1f}", "; ".join([share_line(results[0][1], 0) or "", last_line(results[0][1])])))
    before = stamps(killed)
    results, seconds = timed(start_processes(jobs, args.bundle, killed, args.batch_size))
    rows.append(("the same command again", [code for code, _ in results], f"{seconds:.1f}",
                 "; ".join([share_line(err, index) or last_line(err) for index, (_, err) in enumerate(results)]
                           + [last_line(results[0][1])])))
    after = stamps(killed)
    rewritten = sorted(name for name in before if after.get(name) != before[name])
    resumed_differing = differing_arrays(killed, one)

    print(f"jobs: {args.jobs} ({jobs}), --batch-size {args.batch_size}, bundle: {args.bundle or 'the default model'}")
    print()
    print("| run | exit status | wall s | what it printed |")
    print("|---|---|---|---|")
    for run, code, wall, said in rows:
        print(f"| {run} | {code} | {wall} | {said.replace('|', '/')} |")
    print()
    print(f"- clips of the two-process run differing from the one-process run's (clip, array): {clean_differing}")
    print(f"- clips complete after the kill: {len(before)}; rewritten by the rerun: {rewritten}; written by the "
          f"rerun: {len(after) - len(before)}")
    print(f"- clips of the resumed run differing from the one-process run's: {resumed_differing}")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

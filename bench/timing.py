"""Timing and memory helpers the bench/ scripts share: warm-up, repeated wall-clock runs, median and spread,
peak resident memory, the machine's load. Benchmarks only; nothing here is a test.

    from bench.timing import measure, PeakRSS
    stats = measure(lambda: jax.block_until_ready(f(x)), runs=5, warmup=1, budget_s=30)
    # {'median_ms', 'q1_ms', 'q3_ms', 'iqr_ms', 'min_ms', 'max_ms', 'runs', 'all_ms'}

The caller makes the timed function synchronous (jax.block_until_ready on JAX outputs); a device's async
dispatch would otherwise be timed instead of its work.

Memory: `PeakRSS` reads the process's resident-set high-water mark (VmHWM in /proc/self/status) and, where
the kernel allows it, resets it first (writing 5 to /proc/self/clear_refs), so the peak belongs to the
measured region. It counts everything resident in the process: the Python heap, numpy, torch and XLA
buffers, compiled code, and the model weights already loaded (`base_mb`). Where the reset is refused it
falls back to getrusage's ru_maxrss, the peak since the process started, and says so (`reset: False`).
"""

import os
import platform
import resource
import statistics
import time


def _quartiles(values):
    if len(values) < 2:
        return values[0], values[0]
    q1, _, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return q1, q3


def summarise(times_s):
    """Median and spread (quartiles, IQR, min, max) of wall times in seconds, reported in ms."""
    ms = [1e3 * t for t in times_s]
    q1, q3 = _quartiles(ms)
    return {"median_ms": statistics.median(ms), "q1_ms": q1, "q3_ms": q3, "iqr_ms": q3 - q1,
            "min_ms": min(ms), "max_ms": max(ms), "runs": len(ms), "all_ms": ms}


def measure(call, runs=5, warmup=1, budget_s=None):
    """Time `call()` `runs` times after `warmup` untimed calls; stop early (after at least one timed run)
    once `budget_s` seconds of timed runs are spent. Returns summarise() of the timed runs."""
    for _ in range(warmup):
        call()
    times, start = [], time.perf_counter()
    while len(times) < runs and (not times or budget_s is None or time.perf_counter() - start < budget_s):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return summarise(times)


def measure_interleaved(calls, runs=5, warmup=1, budget_s=None):
    """Time several calls in alternation: each round calls every one of `calls` ({name: call}) once, in order;
    `runs` rounds after `warmup` untimed ones, fewer (at least one) once `budget_s` seconds are spent. On a
    shared machine whose speed drifts, the calls then see the same conditions. {name: summarise(...)}."""
    for _ in range(warmup):
        for call in calls.values():
            call()
    times = {name: [] for name in calls}
    start = time.perf_counter()
    rounds = 0
    while rounds < runs and (not rounds or budget_s is None or time.perf_counter() - start < budget_s):
        for name, call in calls.items():
            t0 = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - t0)
        rounds += 1
    return {name: summarise(values) for name, values in times.items()}


def _status_kb(field):
    try:
        with open("/proc/self/status") as handle:
            for line in handle:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def rss_mb():
    """Current resident set size in MiB (None where /proc is missing)."""
    kb = _status_kb("VmRSS")
    return None if kb is None else kb / 1024


class PeakRSS:
    """with PeakRSS() as peak: ...; then peak.result = {'peak_mb', 'base_mb', 'growth_mb', 'reset', 'what'}."""

    def __enter__(self):
        self.reset = False
        try:
            with open("/proc/self/clear_refs", "w") as handle:
                handle.write("5")  # resets VmHWM to the current RSS (Linux >= 4.0)
            self.reset = _status_kb("VmHWM") is not None
        except OSError:
            pass
        self.base_mb = rss_mb()
        return self

    def __exit__(self, *exc):
        hwm = _status_kb("VmHWM") if self.reset else None
        peak = hwm / 1024 if hwm is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        self.result = {
            "peak_mb": peak, "base_mb": self.base_mb,
            "growth_mb": None if self.base_mb is None else peak - self.base_mb, "reset": self.reset,
            "what": "process RSS high-water mark over this region (VmHWM after clear_refs)" if self.reset
            else "process RSS high-water mark since start (ru_maxrss; the reset was refused)",
        }
        return False


def machine():
    """What the figures depend on: CPU count, load average (the machine may be shared), platform."""
    return {"cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()), "platform": platform.platform(),
            "python": platform.python_version(), "processor": _cpu_model()}


def machine_line(before, after):
    """The opening of a results section: the CPU and the load before and after the run (machine() twice)."""
    return (f"Machine: {before['processor']}, {before['cpu_count']} CPUs, load average {before['load_average'][0]:.1f} "
            f"before and {after['load_average'][0]:.1f} after (shared)")


def print_section(text, out=None):
    """Print a markdown section, and append it to `out` when given (a results file gathers every run)."""
    print(text)
    if out:
        with open(out, "a") as handle:
            handle.write("\n" + text)


def _cpu_model():
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()

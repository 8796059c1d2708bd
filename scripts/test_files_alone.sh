#!/usr/bin/env bash
# Test independence: every test file in its own pytest process (no other module's fixtures, imports or compiled
# code before it), JOBS files at a time; one line per file, then the failures. The runs share one persistent
# compilation cache, so later files load what earlier ones compiled.
#   bash scripts/test_files_alone.sh [JOBS] [OUT]      (default 2 jobs, OUT /tmp/test_files_alone)
set -uo pipefail
cd "$(dirname "$0")/.."
JOBS=${1:-2} OUT=${2:-/tmp/test_files_alone}
rm -rf "$OUT" && mkdir -p "$OUT/logs"
export JAX_COMPILATION_CACHE_DIR="$OUT/jax-cache" JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0.1
one() {  # a test file: its pytest summary line, with its exit status
    local log="$1/logs/$(basename "$2" .py).log"
    .venv/bin/python -m pytest -q -p no:cacheprovider "$2" > "$log" 2>&1
    echo "$? $2 $(tail -n 1 "$log")"
}
export -f one
start=$(date +%s)
ls tests/test_*.py | xargs -P "$JOBS" -I{} bash -c 'one "$0" {}' "$OUT" | tee "$OUT/summary.txt"
echo "$(ls tests/test_*.py | wc -l) files in $(( $(date +%s) - start )) s; failed:"
awk '$1 != 0' "$OUT/summary.txt"
! awk '$1 != 0 {bad = 1} END {exit !bad}' "$OUT/summary.txt"

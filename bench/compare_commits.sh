#!/usr/bin/env bash
# Batch-1 benchmark of two commits on the same machine, in alternation (OLD, NEW, OLD, NEW, ...), so that a
# slow spell of the shared CPU falls on both: each round is one `bench/run.py --quick --batches 1` per
# commit (t2mjax and the PyTorch reference in the same run, so each run has its own ratio).
#   bash bench/compare_commits.sh OLD NEW [ROUNDS] [OUT]     (default 2 rounds, OUT /tmp/compare_commits)
# Each commit runs from a git worktree with this checkout's .venv; OUT/<label><round>/RESULTS.md per run.
set -euo pipefail
cd "$(dirname "$0")/.."
OLD=$1 NEW=$2 ROUNDS=${3:-2} OUT=${4:-/tmp/compare_commits}
mkdir -p "$OUT"
# The worktrees sit in OUT, and the tests' assets read ../shared from a tree: give OUT this checkout's.
[ -e "$OUT/shared" ] || ln -s "$(cd .. && pwd)/shared" "$OUT/shared"
tree() {  # a worktree of commit $1 at $OUT/tree-$1, sharing this checkout's .venv
    local dir="$OUT/tree-$1"
    [ -d "$dir" ] || { git worktree add -q --detach "$dir" "$1"; ln -s "$PWD/.venv" "$dir/.venv"; }
    echo "$dir"
}
run() {  # commit, label, round; older commits run bench/run.py as a script, newer ones as a module
    local dir; dir=$(tree "$1")
    mkdir -p "$OUT/$2$3"
    if grep -q "python -m bench.run" "$dir/bench/run.py"; then entry=(-m bench.run); else entry=(bench/run.py); fi
    (cd "$dir" && PYTHONPATH="$dir" .venv/bin/python "${entry[@]}" --quick --batches 1 \
        --workdir "$OUT/assets-$1" --out-dir "$OUT/$2$3" --name results) > "$OUT/$2$3.log" 2>&1
    grep -E "^\| end_to_end \| 1 \|" "$OUT/$2$3/RESULTS.md"
}
for round in $(seq 1 "$ROUNDS"); do
    echo "round $round: old $OLD"; run "$OLD" old "$round"
    echo "round $round: new $NEW"; run "$NEW" new "$round"
done

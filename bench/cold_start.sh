#!/usr/bin/env bash
# Cold start of the main job (issue 18: at most 60 s on this CPU, set-up excluded, compilation included): copy
# the source tree as a fresh clone would have it (no caches, no outputs) to a temporary folder, then time the
# README's first command there with the set-up's .venv (python -m t2mjax runs the copy: its folder is first on
# sys.path). RUNS=N repeats it, each time in a new copy.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
RUNS=${RUNS:-2}
for run in $(seq 1 "$RUNS"); do
    FRESH=$(mktemp -d /tmp/t2mjax-fresh-XXXXXX)
    tar -c --exclude=./.venv --exclude=./runs --exclude=./out --exclude=./build --exclude=./dist \
        --exclude='*.egg-info' --exclude=__pycache__ --exclude=./.git --exclude=./bundles . | tar -x -C "$FRESH"
    cd "$FRESH"
    start=$(date +%s.%N)
    env -u T2MJAX_BUNDLE "$REPO/.venv/bin/python" -m t2mjax generate --caption "a person strolls along a winding path" \
        --waypoints "0,0,0;100,1.5,4;199,0,8" --frames 200 --out out/clip.npz --mp4 out/clip.mp4 > run.log 2>&1
    end=$(date +%s.%N)
    grep -q "$FRESH/t2mjax" <(env -u T2MJAX_BUNDLE "$REPO/.venv/bin/python" -c "import t2mjax; print(t2mjax.__file__)") \
        || { echo "run $run: the copy's t2mjax was not the one imported"; exit 1; }
    printf 'run %d: %.1f s (main job, fresh copy %s)\n' "$run" "$(echo "$end - $start" | bc)" "$FRESH"
    cd "$REPO"
    rm -rf "$FRESH"
done

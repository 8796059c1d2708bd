#!/usr/bin/env bash
# The offline main job: released-size synthetic assets (random weights in the published layout) -> bundle ->
# one clip along the model card's S-curve, with an mp4 and a BVH. Run after scripts/setup.sh on any machine.
# The weights are random, so the motion is meaningless: this checks that the whole product runs end to end.
# Outputs go to out/synthetic/ (OUT=DIR to change). Rerunning rebuilds everything.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
OUT=${OUT:-out/synthetic}
mkdir -p "$OUT"
step() { echo "== $*"; }
timed() { local start=$SECONDS; "$@"; echo "   ($((SECONDS - start)) s)"; }

step "synthetic released-size assets -> $OUT"
timed "$PY" -m tests.synthetic_assets "$OUT" --size released --force
step "t2mjax convert (md5 check off: these are not the published files)"
timed "$PY" -m t2mjax convert --assets "$OUT/assets" --clip "$OUT/clip-text" --out "$OUT/bundle" --no-md5-check --force
step "t2mjax generate"
rm -f "$OUT/clip.npz" "$OUT/clip.mp4" "$OUT/clip.bvh"
timed "$PY" -m t2mjax generate --bundle "$OUT/bundle" --caption "a neutral paced forward walk from start to finish" \
    --waypoints "0,0,0;100,1.5,4;199,0,8" --frames 200 --seed 0 \
    --out "$OUT/clip.npz" --mp4 "$OUT/clip.mp4" --bvh "$OUT/clip.bvh"
ls -l "$OUT/clip.npz" "$OUT/clip.mp4" "$OUT/clip.bvh"

#!/usr/bin/env bash
# Retrains the shipped controller (t2mjax/weights/controller/controller; card: t2mjax/weights/controller/CARD.md):
#   dataset (the 8 shared clips, mirrored; reused when $DATA exists) -> python -m train.controller (small
#   size, class caption features, pursuit prior, half real windows, held-out clips 02 and 06)
#   -> `t2mjax eval` of the controller system on the held-out clips -> the component copied into the package.
# At most 15 minutes of training on the project's 2-core CPU (--minutes 14 caps the loop; 400 steps are the
# plan). The card's figures come from $RUN/eval/report.md. Run after scripts/setup.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
CLIPS=${CLIPS:-../shared/data/kimodo-soma30-examples}
DATA=${DATA:-runs/data/shared}
RUN=${RUN:-runs/controller/shipped}
TARGET=${TARGET:-t2mjax/weights/controller/controller}
HELD_OUT=02_multi_text_prompt,06_root_waypoints

if [ ! -f "$DATA/index.json" ]; then
    echo "== dataset: $CLIPS -> $DATA (mirrored copies included)"
    "$PY" -m t2mjax data build "$CLIPS" --out "$DATA" --mirror
fi

echo "== controller -> $RUN ($(date -u +%H:%M:%S))"
"$PY" -m train.controller --out "$RUN" --dataset "$DATA" --held-out "$HELD_OUT" --steps 400 --minutes 14 \
    --real-share 0.5 --caption-features class --size small --log-every 20 --no-progress

echo "== t2mjax eval on the held-out clips -> $RUN/eval ($(date -u +%H:%M:%S))"
"$PY" -m t2mjax eval --dataset "$DATA" --out "$RUN/eval" --systems controller --controller "$RUN/controller" \
    --only-clips "$HELD_OUT" --no-plots --quiet

echo "== $RUN/controller -> $TARGET"
rm -rf "$TARGET"
mkdir -p "$(dirname "$TARGET")"
cp -r "$RUN/controller" "$TARGET"
du -sh "$TARGET"

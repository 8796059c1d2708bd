#!/usr/bin/env bash
# Retrains the packaged default model t2mjax-small from the shared clips and refreshes its card's figures:
#   scripts/train_body.sh (dataset with mirroring, VQ-VAE, then the body GPT on seeded caption features)
#   -> controller (the shipped one, t2mjax/weights/controller, unless RETRAIN_CONTROLLER=1)
#   -> text table of the GPT's training captions -> `t2mjax bundle` into t2mjax/weights/t2mjax-small
#   -> `t2mjax eval` (engine system, 160 cases) -> bench/default_model.py (the card's must-show figures).
# At most 45 minutes on the project's 2-core CPU. The card's prose (CARD.md) is kept; its files table is
# rewritten (scripts/card_files.py); the figures land in bench/results/default_model.{md,json} and
# RUNS/eval/report.md, to be copied into the card. Run after scripts/setup.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
DATA=${DATA:-runs/data/shared}
BODY=${BODY:-runs/body}
RUNS=${RUNS:-runs/default_model}
MODEL=${MODEL:-t2mjax/weights/t2mjax-small}
CONTROLLER=${CONTROLLER:-t2mjax/weights/controller/controller}
FIGURES=${FIGURES:-bench/results/default_model}  # bench/default_model.py writes FIGURES.md and FIGURES.json
mkdir -p "$RUNS"
step() { echo "== $* ($(date -u +%H:%M:%S))"; }
timed() { local start=$SECONDS; "$@"; echo "   ($((SECONDS - start)) s)"; }
START=$SECONDS

step "body: scripts/train_body.sh (dataset -> $DATA, VQ -> $BODY/vq/vq, GPT -> $BODY/gpt/gpt)"
timed env DATA="$DATA" OUT="$BODY" bash scripts/train_body.sh

if [ "${RETRAIN_CONTROLLER:-0}" = 1 ]; then
    step "controller: scripts/train_controller.sh"
    timed bash scripts/train_controller.sh
fi
[ -d "$CONTROLLER" ] || { echo "no controller component at $CONTROLLER (set CONTROLLER=DIR)"; exit 1; }
echo "   controller: $CONTROLLER"

STATS="$BODY/vq/stats"
[ -d "$STATS" ] || STATS="$DATA/bones_stats"
step "text table of the GPT's training captions -> $RUNS/text"
timed "$PY" -m train.text_table --gpt "$BODY/gpt/gpt" --out "$RUNS/text" --force

step "t2mjax bundle -> $MODEL (its CARD.md is kept)"
CARD_COPY="$RUNS/CARD.md.keep"
[ -f "$MODEL/CARD.md" ] && cp "$MODEL/CARD.md" "$CARD_COPY"
timed "$PY" -m t2mjax bundle --vq "$BODY/vq/vq" --gpt "$BODY/gpt/gpt" --controller "$CONTROLLER" \
    --stats "$STATS" --text "$RUNS/text" --out "$MODEL" --force
[ -f "$CARD_COPY" ] && cp "$CARD_COPY" "$MODEL/CARD.md"
if [ -f "$MODEL/CARD.md" ]; then "$PY" scripts/card_files.py "$MODEL"; fi
du -sb "$MODEL"
BYTES=$(du -sb "$MODEL" | cut -f1)
[ "$BYTES" -le $((30 * 1024 * 1024)) ] || { echo "FAIL: $MODEL is $BYTES bytes, more than 30 MB"; exit 1; }

step "t2mjax eval: the engine system on the shared clips (8 clips x 5 modes x 4 seeds)"
timed "$PY" -m t2mjax eval --dataset "$DATA" --systems engine --bundle "$MODEL" --cleanup --out "$RUNS/eval" --quiet

step "the card's figures: bench/default_model.py"
# It exits 1 when a must-show bound is not met (the bone lengths, at present): say so, the bundle is written.
timed "$PY" -m bench.default_model --dataset "$DATA" --bundle "$MODEL" --out "$FIGURES" \
    || echo "note: a must-show bound is not met (Checks in $FIGURES.md)"

echo "== done in $(((SECONDS - START) / 60)) min $(((SECONDS - START) % 60)) s: $MODEL"

#!/usr/bin/env bash
# The measured body runs (issue 16) on the shared clips: dataset build with mirroring, the VQ-VAE, then the
# windowed body GPT on its tokens with seeded caption features (what the default model's text table gives).
# The measured runs are runs/body/{vq,gpt} (bench/results/train_body.md); this script writes to OUT
# (default runs/body-rerun, so that it never resumes or replaces them) the same runs by their step counts: the
# same batches and keys, so the same parameters (a run's step n draws from fold_in(key, n)). A rerun into an
# existing OUT resumes it. Unloaded, the whole script takes well under 20 minutes on the 2-core CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
DATA=${DATA:-runs/data/shared}
OUT=${OUT:-runs/body-rerun}
VQ_STEPS=${VQ_STEPS:-3790}  # what the measured VQ run reached in 10 minutes
GPT_STEPS=${GPT_STEPS:-1872}  # what the measured GPT run reached in 10 minutes
# Overrides for other corpora (scripts/train_captured_model.sh): a budget per stage ("--minutes M" and/or
# "--steps N"), the GPT's caption features, BUILD=0 to use DATA as it is, TRAIN_VQ=0 to take OUT/vq as it is,
# TRAIN_GPT=0 to stop after the VQ, SAMPLE=0 to skip the seeded sample.
VQ_BUDGET=${VQ_BUDGET:-"--steps $VQ_STEPS"}
GPT_BUDGET=${GPT_BUDGET:-"--steps $GPT_STEPS"}
CAPTION_FEATURES=${CAPTION_FEATURES:-seeded}
step() { echo "== $*"; }
timed() { local start=$SECONDS; "$@"; echo "   ($((SECONDS - start)) s)"; }

if [ "${BUILD:-1}" = 1 ]; then
step "dataset (mirrored) -> $DATA"
timed "$PY" -m t2mjax data build "${SRC:-../shared/data/kimodo-soma30-examples}" --mirror --out "$DATA" --quiet
fi
if [ "${TRAIN_VQ:-1}" = 1 ]; then
step "VQ-VAE -> $OUT/vq"
timed "$PY" -m t2mjax train vq --dataset "$DATA" --out "$OUT/vq" $VQ_BUDGET \
    --lr 6e-4 --warm-up 100 --root-weight 30 --no-progress
fi
if [ "${TRAIN_GPT:-1}" = 1 ]; then
step "body GPT (windowed, $CAPTION_FEATURES caption features) -> $OUT/gpt"
timed "$PY" -m t2mjax train gpt --dataset "$DATA" --vq "$OUT/vq/vq" --out "$OUT/gpt" $GPT_BUDGET \
    --eval-every 250 --windowed --caption-features "$CAPTION_FEATURES" --lr 1e-3 --no-progress
fi
if [ "${SAMPLE:-1}" = 1 ]; then
step "sampled clip: bone lengths against the skeleton"
timed "$PY" -m bench.body_sample --vq "$OUT/vq/vq" --gpt "$OUT/gpt/gpt" --seeds 2 --out "$OUT/sample.json"
fi

#!/usr/bin/env bash
# Retrains the whole model from the captured corpus (Bandai-Namco-2 retargeted onto SOMA-30, docs/DATA.md):
#   dataset (mirrored; reused when $DATA/index.json exists) -> scripts/train_body.sh (VQ-VAE, then the windowed
#   body GPT on MiniLM caption features) -> controller on the corpus' root paths (python -m train.controller,
#   the same features, the five waypoint modes) -> `t2mjax bundle --minilm-package` -> VQ reconstruction on the
#   held-out takes (bench/vq_recon.py) -> the captured benchmark (`t2mjax eval`, test split, body evaluator) ->
#   20 free-text captions (bench/free_text.py) -> the controller's speed per style (bench/controller_style_speed.py).
# Every training stage resumes from its last checkpoint: stop it (after a checkpoint, or with Ctrl-C in the
# foreground) and rerun with the same RUNS to go on. Budgets are update steps, so a stage split across sittings
# ends with the parameters of an unbroken run (a step n draws from fold_in(key, n)); the defaults are the steps of
# the shipped t2mjax-captured model (its CARD.md: about 80 minutes of training on the 2-core CPU). Run after
# scripts/setup.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
SRC=${SRC:-../shared/data/bandai-namco-2}
DATA=${DATA:-runs/data/captured}
RUNS=${RUNS:-runs/captured}
MODEL=${MODEL:-$RUNS/bundle}  # copy to t2mjax/weights/ only when its figures are worth shipping (CARD.md)
VQ_STEPS=${VQ_STEPS:-5673}
GPT_STEPS=${GPT_STEPS:-12000}
GPT_DECAY_STEP=${GPT_DECAY_STEP:-6000}  # the GPT's learning rate drops 20-fold here
CONTROLLER_STEPS=${CONTROLLER_STEPS:-2000}
REAL_SHARE=${REAL_SHARE:-0.75}  # share of controller windows cut from the corpus' real root paths
FREE_SHARE=${FREE_SHARE:-0.25}  # share of those given only their start: the caption sets the pace (docs/CONTROLLER.md)
EVAL_CLIPS=${EVAL_CLIPS:-}  # ID[,ID] of test clips for `t2mjax eval`; empty: the whole test split
EVAL_SEEDS=${EVAL_SEEDS:-1}
# The corpus' licence binds the weights (CC BY-NC 4.0); the bundle's manifest records it and its attribution.
ATTRIBUTION="Bandai Namco Research Inc., Bandai-Namco-Research-Motiondataset (Kobayashi et al. 2023, arXiv 2306.08861)"
# Stages to run; leave one out to take its output as it is (a finished VQ's end-of-run evaluation over every
# clip takes minutes, and a rerun repeats it). vq_recon repeats that evaluation with the root-aligned figures.
STAGES=${STAGES:-"vq gpt controller bundle vq_recon eval free_text speeds"}
has() { [[ " $STAGES " == *" $1 "* ]]; }
step() { echo "== $* ($(date -u +%H:%M:%S))"; }
timed() { local start=$SECONDS; "$@"; echo "   ($((SECONDS - start)) s)"; }
START=$SECONDS
mkdir -p "$RUNS"

if [ ! -f "$DATA/index.json" ]; then
    step "dataset: $SRC -> $DATA (mirrored copies included)"
    timed "$PY" -m t2mjax data build "$SRC" --mirror --out "$DATA" --quiet
fi

if has vq || has gpt; then
    TRAIN_VQ=0 TRAIN_GPT=0
    has vq && TRAIN_VQ=1
    has gpt && TRAIN_GPT=1
    step "body: scripts/train_body.sh (VQ -> $RUNS/vq/vq, GPT on minilm features -> $RUNS/gpt/gpt)"
    timed env DATA="$DATA" OUT="$RUNS" BUILD=0 SAMPLE=0 TRAIN_VQ=$TRAIN_VQ TRAIN_GPT=$TRAIN_GPT CAPTION_FEATURES=minilm \
        VQ_BUDGET="--steps $VQ_STEPS" GPT_BUDGET="--steps $GPT_STEPS --decay-steps $GPT_DECAY_STEP" \
        bash scripts/train_body.sh
fi

if has controller; then
    step "controller on the corpus' root paths, minilm features -> $RUNS/controller"
    timed "$PY" -m train.controller --out "$RUNS/controller" --dataset "$DATA" --steps "$CONTROLLER_STEPS" \
        --real-share "$REAL_SHARE" --free-share "$FREE_SHARE" --caption-features minilm --size small --log-every 20 --no-progress
fi

if has bundle; then
    # The sentence encoder comes from its own package (the manifest names it), so the bundle holds no copy.
    step "t2mjax bundle --minilm-package -> $MODEL"
    timed "$PY" -m t2mjax bundle --vq "$RUNS/vq/vq" --gpt "$RUNS/gpt/gpt" \
        --controller "$RUNS/controller/controller" --stats "$RUNS/vq/stats" --minilm-package --out "$MODEL" --force \
        --licence CC-BY-NC-4.0 --attribution "$ATTRIBUTION"
    echo "   $MODEL: $(du -sb "$MODEL" | cut -f1) bytes (limit $((30 * 1024 * 1024)))"
fi

if has vq_recon; then
    step "VQ reconstruction on the held-out takes -> $RUNS/vq_recon.json"
    timed "$PY" -m bench.vq_recon --vq "$RUNS/vq/vq" --dataset "$DATA" --out "$RUNS/vq_recon.json"
fi

if has eval; then
    # The captured benchmark (bench/results/eval_captured.md): one held-out take per content x style cell, the
    # five modes, the engine raw and with the cleanup, judged by the body evaluator.
    step "t2mjax eval: the captured benchmark on the test split -> $RUNS/eval"
    ONLY=()
    [ -n "$EVAL_CLIPS" ] && ONLY=(--only-clips "$EVAL_CLIPS")
    timed "$PY" -m t2mjax eval --dataset "$DATA" --split test --per-cell 1 "${ONLY[@]}" --seeds "$EVAL_SEEDS" \
        --systems gt,controller,engine --controller "$MODEL/controller" --bundle "$MODEL" --cleanup \
        --body-evaluator --no-plots --out "$RUNS/eval" --quiet
fi

if has free_text; then
    step "free text: 20 captions in other words than the templates, the evaluator's labels -> $RUNS/free_text.json"
    timed "$PY" -m bench.free_text --bundle "$MODEL" --out "$RUNS/free_text.json"
fi

if has speeds; then
    step "the controller's speed per style on held-out windows, timed and free -> $RUNS/style_speed.json"
    timed "$PY" -m bench.controller_style_speed --run "$RUNS/controller" --dataset "$DATA" --out "$RUNS/style_speed.json"
fi

echo "== done in $(((SECONDS - START) / 60)) min $(((SECONDS - START) % 60)) s: $MODEL"

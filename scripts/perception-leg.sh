#!/usr/bin/env bash
# One perception training leg, start to ship: render the leg's training frames (and the
# held-out set, whose recipe is fixed, when missing), train from the shipped weights with
# configs/perception-leg.toml, then ship the best validated checkpoint into models/perception
# only if it beats the shipped model on the held-out set (both scored in the same run), with
# the leg appended to the manifest's ledger.
#
#   scripts/perception-leg.sh train SEED_BASE   # render + train (resumes an interrupted leg)
#   scripts/perception-leg.sh ship              # score, compare, ship if better
#                                               # (NOTE="..." adds a note to the ledger row)
#
# SEED_BASE is the leg's episode seed base for its training frames: a number no earlier leg
# used, never 1 (the held-out base). Training runs under `nice`, so other work on the machine
# goes first; SIGSTOP / SIGCONT the trainer to pause it while timing anything.
set -euo pipefail
cd "$(dirname "$0")/.."
WAYGUARD=${WAYGUARD:-target/release/wayguard}
CACHE=${CACHE:-$HOME/.cache/wayguard}
DATA=$CACHE/data
RUN=${RUN:-$CACHE/runs/perception-leg}
FRAMES=${FRAMES:-8000}

case "${1:-}" in
train)
    seed=${2:?give the training seed base of the leg}
    [[ "$seed" != 1 ]] || { echo "seed base 1 is the held-out set's" >&2; exit 2; }
    mkdir -p "$RUN"
    recipe=$RUN/recipe.sh
    {
        echo "# Training frames of this leg, then the fixed held-out set."
        echo "wayguard dataset gen --scenario mixed --frames $FRAMES --size 512x260 --every 10 --per-sequence 5 --val-every 0 --seed $seed --out $DATA/sim-train-leg"
        echo "wayguard dataset gen --scenario mixed --frames 500 --size 512x260 --every 10 --per-sequence 5 --val-every 1 --seed 1 --out $DATA/sim-val"
    } >"$recipe.partial"
    mv "$recipe.partial" "$recipe"
    # A folder is complete when its marker exists; an interrupted render starts again.
    if [[ ! -f $DATA/sim-train-leg/.seed-$seed ]]; then
        rm -rf "$DATA/sim-train-leg"
        nice "$WAYGUARD" dataset gen --scenario mixed --frames "$FRAMES" --size 512x260 --every 10 \
            --per-sequence 5 --val-every 0 --seed "$seed" --out "$DATA/sim-train-leg"
        touch "$DATA/sim-train-leg/.seed-$seed"
    fi
    if [[ ! -f $DATA/sim-val/.complete ]]; then
        rm -rf "$DATA/sim-val"
        nice "$WAYGUARD" dataset gen --scenario mixed --frames 500 --size 512x260 --every 10 \
            --per-sequence 5 --val-every 1 --seed 1 --out "$DATA/sim-val"
        touch "$DATA/sim-val/.complete"
    fi
    # A leg with a checkpoint resumes from it; one stopped before its first checkpoint has
    # nothing to resume and starts again (--force discards its run.json and curves; the
    # trainer refuses a run directory that holds a run otherwise). A fresh leg's folder holds
    # only recipe.sh, which is no run.
    start=()
    if [[ -f $RUN/checkpoint/state.json ]]; then
        start=(--resume)
    elif [[ -f $RUN/run.json ]]; then
        start=(--force)
    fi
    exec nice -n 19 "$WAYGUARD" train perception --config configs/perception-leg.toml \
        --run-dir "$RUN" "${start[@]}"
    ;;
ship)
    "$WAYGUARD" eval perception --model "$RUN/best.safetensors" --data "$DATA/sim-val" \
        --ship models/perception --manifest-from "$RUN" --recipe "$RUN/recipe.sh" \
        --only-if-better pq --out "$RUN/eval.json" ${NOTE:+--leg-note "$NOTE"}
    ;;
*)
    sed -n '2,13p' "$0" >&2
    exit 2
    ;;
esac

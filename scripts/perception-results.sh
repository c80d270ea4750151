#!/usr/bin/env bash
# The perception results in results/perception.md: the shipped model on the 500 held-out
# simulator frames (episode seed base 1, never trained on; every metric with its bootstrap
# interval, per class), its training ledger, the instance-branch check on held-out frames with
# a picture of targets beside predictions (docs/images/perception-heldout.png), and the
# training-step throughput of each backend side by side in one run.
#
# WAYGUARD_TCH names a wayguard built with `--features tch` (docs/training.md); without it only
# flex is timed. Pause any training leg first: the throughput rows are timings.
set -euo pipefail
cd "$(dirname "$0")/.."
WAYGUARD=${WAYGUARD:-target/release/wayguard}
WAYGUARD_TCH=${WAYGUARD_TCH:-target/tch/release/wayguard}
DATA=${DATA:-$HOME/.cache/wayguard/data}
MODEL=models/perception/perception.safetensors
[[ -f $DATA/sim-val/.complete ]] || {
    rm -rf "$DATA/sim-val"
    "$WAYGUARD" dataset gen --scenario mixed --frames 500 --size 512x260 --every 10 \
        --per-sequence 5 --val-every 1 --seed 1 --out "$DATA/sim-val"
    touch "$DATA/sim-val/.complete"
}
mkdir -p results docs/images
out=results/perception.md
{
    echo "# Perception: the shipped model on held-out simulator frames"
    echo
    echo "Made by \`scripts/perception-results.sh\` at commit $(git rev-parse --short HEAD)."
    echo
    echo "## Held-out metrics (500 frames, episode seed base 1, 512x260)"
    echo
    echo '```sh'
    echo "wayguard eval perception --model $MODEL --data ~/.cache/wayguard/data/sim-val"
    echo '```'
    echo
    "$WAYGUARD" eval perception --model "$MODEL" --data "$DATA/sim-val"
    echo
    echo "## Training ledger (\`wayguard vision ledger\`)"
    echo
    "$WAYGUARD" vision ledger models/perception/manifest.json
    echo
    echo "## Instance branch on held-out frames (\`wayguard vision show-targets\`)"
    echo
    echo "![targets and predictions](../docs/images/perception-heldout.png)"
    echo
    echo "Each row a held-out frame; left three: the targets (panoptic ground truth, center"
    echo "heatmap, offsets coloured by direction), right three: the shipped model's."
    echo
    "$WAYGUARD" vision show-targets --data "$DATA/sim-val" --frames 6 --model "$MODEL" \
        --out docs/images/perception-heldout.png | tail -n +3
    echo
    echo "## Training step per backend (\`wayguard bench train-step\`, one run)"
    echo
    backends=(--backend flex)
    if [[ -x $WAYGUARD_TCH ]]; then
        torch_lib=$(python3 -c 'import os, torch; print(os.path.dirname(torch.__file__))' 2>/dev/null)/lib
        backends+=(--backend libtorch)
        LD_LIBRARY_PATH=$torch_lib "$WAYGUARD_TCH" bench train-step "${backends[@]}" --repeats 10
    else
        "$WAYGUARD" bench train-step "${backends[@]}" --repeats 10
        echo
        echo "(libtorch not timed: no wayguard built with --features tch at $WAYGUARD_TCH)"
    fi
} >"$out.partial"
mv "$out.partial" "$out"
echo "wrote $out and docs/images/perception-heldout.png"

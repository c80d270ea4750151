#!/usr/bin/env bash
# The perception network's data: 6,000 training frames (episode seeds from base 0) and 500
# held-out frames (base 1, never used in training), 512x260 Cityscapes layout, one frame every
# 10 decisions, 5 frames per episode. The recipe that `models/perception/manifest.json` records.
set -euo pipefail
cd "$(dirname "$0")/.."
WAYGUARD=${WAYGUARD:-target/release/wayguard}
DATA=${DATA:-$HOME/.cache/wayguard/data}
"$WAYGUARD" dataset gen --scenario mixed --frames 6000 --size 512x260 --every 10 \
    --per-sequence 5 --val-every 0 --seed 0 --out "$DATA/sim-train"
"$WAYGUARD" dataset gen --scenario mixed --frames 500 --size 512x260 --every 10 \
    --per-sequence 5 --val-every 1 --seed 1 --out "$DATA/sim-val"

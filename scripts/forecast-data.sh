#!/usr/bin/env bash
# The forecaster's sequence data, exactly as used for the shipped model: training (seed 0),
# validation (seed 1), held-out seeds (seed 2) and held-out towns (seed 3, town_seed 1007 for
# every preset of `mixed`). The person stands still over the 12 future frames
# (`--future-ego standing`): the targets are the world's motion from the camera at the split
# point, as the shield uses a forecast. The training set also stores every masked pixel's
# instance value (`--instances`), from which the forecaster's motion targets are made. About
# 30 minutes on 2 cores (gen-seq uses one), 6 GB.
# Usage: scripts/forecast-data.sh [OUT_DIR]   (default ~/.cache/wayguard/data/forecast-standing)
set -euo pipefail
cd "$(dirname "$0")/.."
G="${WAYGUARD:-target/release/wayguard}"
OUT="${1:-$HOME/.cache/wayguard/data/forecast-standing}"
mkdir -p "$OUT"
common=(dataset gen-seq --scenario mixed --past 16 --future 12 --size 128x64 --semantic --future-ego standing --json)
"$G" "${common[@]}" --sequences 200 --seed 1 --out "$OUT/val"
"$G" "${common[@]}" --sequences 500 --seed 2 --out "$OUT/test"
"$G" "${common[@]}" --sequences 500 --seed 3 --config configs/heldout-towns.toml --out "$OUT/test-towns"
"$G" "${common[@]}" --instances --sequences 8000 --seed 0 --out "$OUT/train"

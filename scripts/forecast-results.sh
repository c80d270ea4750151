#!/usr/bin/env bash
# The forecaster's results in results/forecast/: the trained ConvGRU against copy-last,
# constant velocity and the centroid GRU on the held-out seeds (test, seed 2) and the held-out
# towns (test-towns, seed 3), each with report.json, iou_per_horizon.png and reliability.png.
# Also ships the models (models/forecast/ with the manifest) and runs the streaming bench.
#
# RUN is the run directory of `wayguard train forecast --config configs/forecast.toml`; the
# centroid GRU is trained into RUN/centroid_gru/ first if it is not there. DATA holds the
# folders of scripts/forecast-data.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
WAYGUARD=${WAYGUARD:-target/release/wayguard}
RUN=${RUN:-$HOME/.cache/wayguard/runs/forecast}
DATA=${DATA:-$HOME/.cache/wayguard/data/forecast-standing}
mkdir -p results/forecast
if [ ! -f "$RUN/centroid_gru/centroid_gru.safetensors" ]; then
    "$WAYGUARD" train forecast --config configs/forecast.toml --run-dir "$RUN" --centroid-gru
fi
"$WAYGUARD" plot "$RUN" > /dev/null
for f in curves.csv curves.png validation.jsonl config.toml run.json; do
    if [ -f "$RUN/$f" ]; then cp "$RUN/$f" results/forecast/; fi
done
"$WAYGUARD" eval forecast --model "$RUN/best.safetensors" \
    --centroid-gru "$RUN/centroid_gru/centroid_gru.safetensors" --data "$DATA/test" \
    --ship models/forecast --manifest-from "$RUN" --recipe scripts/forecast-data.sh \
    --out results/forecast/test | tee results/forecast/test.txt
"$WAYGUARD" eval forecast --model models/forecast/forecast.safetensors \
    --centroid-gru models/forecast/centroid_gru.safetensors --data "$DATA/test-towns" \
    --out results/forecast/test-towns | tee results/forecast/test-towns.txt
"$WAYGUARD" bench forecast --model models/forecast/forecast.safetensors \
    | tee results/forecast/bench.txt
"$WAYGUARD" bench forecast --model models/forecast/forecast.safetensors --mc-samples 1 \
    | tee results/forecast/bench-mc1.txt

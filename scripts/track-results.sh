#!/usr/bin/env bash
# The local world model in closed loop: the deployed pipeline (learned observation, pipeline
# shield) with and without its tracker ([tracker] enabled = false), the same episodes for
# both, on evaluation seed 1. Perception is the simulator's exact panoptic frame
# (--perception ground-truth), so that the rows differ only in the forecast the shield reads;
# `PERCEPTION=learned` runs the shipped network instead (about 10 times the cost).
#
#   scripts/track-results.sh                 # every row below, then results/track.md
#   ROWS="ppo-mixed" EPISODES=50 scripts/track-results.sh
#
# Rows: ppo-mixed (the shipped policy on mixed), random-signalized, random-unsignalized,
# random-occluded (the random policy on the crossings, with its unshielded rate beside).
set -euo pipefail
cd "$(dirname "$0")/.."
WAYGUARD=${WAYGUARD:-target/release/wayguard}
OUT=${OUT:-$HOME/.cache/wayguard/track-eval}
EPISODES=${EPISODES:-300}
PERCEPTION=${PERCEPTION:-ground-truth}
THREADS=${THREADS:-1}
ROWS=${ROWS:-"ppo-mixed random-signalized random-unsignalized random-occluded"}
mkdir -p "$OUT"
off=$OUT/tracker-off.toml
printf '[tracker]\nenabled = false\n' >"$off"

run() { # name model scenario
    local name=$1 model=$2 scenario=$3
    for forecast in tracker copy-last; do
        local extra=()
        [[ $forecast == copy-last ]] && extra=(--guide-config "$off")
        local json=$OUT/$name-$forecast-$PERCEPTION.json
        [[ -s $json ]] && continue
        "$WAYGUARD" eval policy --model "$model" --scenario "$scenario" --episodes "$EPISODES" \
            --seed 1 --obs learned --shield pipeline --perception "$PERCEPTION" \
            --threads "$THREADS" "${extra[@]}" --json >"$json.partial"
        mv "$json.partial" "$json"
    done
    if [[ $model == random ]]; then
        local json=$OUT/$name-unshielded.json
        [[ -s $json ]] || { "$WAYGUARD" eval policy --model random --scenario "$scenario" \
            --episodes "$EPISODES" --seed 1 --json >"$json.partial" && mv "$json.partial" "$json"; }
    fi
}

for row in $ROWS; do
    case $row in
    ppo-mixed) run ppo-mixed models/policy/policy.safetensors mixed ;;
    random-signalized) run random-signalized random signalized-crossing ;;
    random-unsignalized) run random-unsignalized random unsignalized-crossing ;;
    random-occluded) run random-occluded random occluded-crossing ;;
    *) echo "unknown row $row" >&2; exit 2 ;;
    esac
done
python3 scripts/analysis/track_table.py "$OUT" "$PERCEPTION" >results/track.md
echo "wrote results/track.md"

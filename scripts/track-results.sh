#!/usr/bin/env bash
# The local world model in closed loop: the deployed pipeline (learned observation, pipeline
# shield) with and without its tracker ([tracker] enabled = false), the same episodes for
# both, on evaluation seed 1. Perception is the simulator's exact panoptic frame
# (--perception ground-truth), so that the rows differ only in the forecast the shield reads;
# `PERCEPTION=learned` runs the shipped network instead (about 10 times the cost).
#
#   scripts/track-results.sh                 # the rows of results/track.md (about 2 h)
#   ROWS="random-unsignalized" EPISODES=100 THREADS=2 scripts/track-results.sh
#
# Rows: ppo-mixed (the shipped policy on mixed), random-signalized, random-unsignalized,
# random-occluded (the random policy on the crossings, with its unshielded rate beside);
# tracking-mixed (`eval tracker`, the classical planner walking: MOTA, displacement, memory)
# and danger-unsignalized (`eval tracker`, the random policy walking into the road: vehicle
# danger per action), TRACK_EPISODES episodes each; latency (`bench guide`, the forecast
# stage with and without the tracker, alternating runs).
set -euo pipefail
cd "$(dirname "$0")/.."
WAYGUARD=${WAYGUARD:-target/release/wayguard}
OUT=${OUT:-$HOME/.cache/wayguard/track-eval}
EPISODES=${EPISODES:-300}
PERCEPTION=${PERCEPTION:-ground-truth}
THREADS=${THREADS:-1}
TRACK_EPISODES=${TRACK_EPISODES:-20}
# The rows of results/track.md (latency is timed: run it on an otherwise idle machine).
ROWS=${ROWS:-"ppo-mixed tracking-mixed danger-unsignalized latency"}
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
    tracking-mixed | danger-unsignalized)
        json=$OUT/$row.json
        if [[ ! -s $json ]]; then
            if [[ $row == tracking-mixed ]]; then args=(--scenario mixed --policy heuristic)
            else args=(--scenario unsignalized-crossing --policy random); fi
            "$WAYGUARD" eval tracker "${args[@]}" --episodes "$TRACK_EPISODES" --seed 1 \
                --out "$json.partial" >"$OUT/$row.md"
            mv "$json.partial" "$json"
        fi
        ;;
    latency)
        # Timed: run on an otherwise idle machine. Alternating, so that drift shows.
        for i in 1 2; do
            for forecast in tracker copy-last; do
                extra=()
                [[ $forecast == copy-last ]] && extra=(--guide-config "$off")
                "$WAYGUARD" bench guide --perception ground-truth --frames 200 --seed 3 \
                    "${extra[@]}" --json >"$OUT/latency-$forecast-$i.json"
            done
        done
        ;;
    *) echo "unknown row $row" >&2; exit 2 ;;
    esac
done
python3 scripts/analysis/track_table.py "$OUT" "$PERCEPTION" >results/track.md
echo "wrote results/track.md"

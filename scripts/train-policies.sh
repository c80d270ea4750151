#!/usr/bin/env bash
# Trains every policy of table 5.7 (docs/rl.md, "Training recipe"), seed 0 of configs/policy.toml:
# PPO from scratch (1M decisions); PPO-Lagrangian and CPO from it (500k more); the shielded
# twins from their unshielded twin (100k more with the shield in the loop). For the 50-number
# vector state and for the vector-map observation (the same and the navigation map's
# clearance rays), whose PPO-Lagrangian + shield is the shipped policy.
# A finished run is skipped; one cut short is resumed from its last checkpoint, or started
# again (--force) when it stopped before its first one.
#
# About 8 min per 1M unshielded decisions and 16 min per 100k shielded ones on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
WAYGUARD=${WAYGUARD:-target/release/wayguard}
RUNS=${RUNS:-$HOME/.cache/wayguard/runs}
CONFIG=configs/policy.toml
mkdir -p "$RUNS"
train() {
    local run=$1
    shift
    [ -f "$RUNS/$run/policy.safetensors" ] && [ -f "$RUNS/$run/trained" ] && return 0
    local start=()
    if [ -f "$RUNS/$run/checkpoint/state.json" ]; then
        start=(--resume)
    elif [ -f "$RUNS/$run/run.json" ]; then
        start=(--force)
    fi
    "$WAYGUARD" train policy --config "$CONFIG" --run-dir "$RUNS/$run" "${start[@]}" "$@"
    touch "$RUNS/$run/trained"
}
for obs in vector vector-map; do
    prefix=policy
    [ "$obs" = vector-map ] && prefix=policy-map
    train $prefix-ppo --observation $obs --algo ppo
    train $prefix-ppo-lag --observation $obs --algo ppo-lag \
        --init "$RUNS/$prefix-ppo/policy.safetensors" --steps 500000
    train $prefix-ppo-lag-shield --observation $obs --algo ppo-lag --shield on \
        --init "$RUNS/$prefix-ppo-lag/policy.safetensors" --steps 100000
    train $prefix-cpo --observation $obs --algo cpo \
        --init "$RUNS/$prefix-ppo/policy.safetensors" --steps 500000
done
# PPO + shield, the ablation's fourth variant, for the vector state (the vector-map one was not
# trained: it would take 16 min more and only PPO-Lagrangian + shield is shipped).
train policy-ppo-shield --observation vector --algo ppo --shield on \
    --init "$RUNS/policy-ppo/policy.safetensors" --steps 100000

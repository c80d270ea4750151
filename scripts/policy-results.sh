#!/usr/bin/env bash
# The safe-RL results in results/: table 5.7 (every trained variant, the heuristic planner and
# CPO, each with and without the shield at deployment) and table 5.4 for the shipped
# PPO-Lagrangian + shield policy (privileged observations with the ground-truth shield, and
# learned observations through the deployed pipeline), all on evaluation seed 1, which no
# training run draws from. Also ships the policy (models/policy/ with its manifest).
#
# RUNS holds the run directories of `wayguard train policy` (README: training recipe); each
# run's curves (CSV and PNG), config, command and run.json are kept in results/policy-runs/.
set -euo pipefail
cd "$(dirname "$0")/.."
WAYGUARD=${WAYGUARD:-target/release/wayguard}
RUNS=${RUNS:-$HOME/.cache/wayguard/runs}
ABLATION_EPISODES=${ABLATION_EPISODES:-100}
# Raster decisions render the simulator's futures (about 10x dearer), hence fewer episodes.
RASTER_EPISODES=${RASTER_EPISODES:-50}
POLICY_EPISODES=${POLICY_EPISODES:-300}
LEARNED_EPISODES=${LEARNED_EPISODES:-6}
COMPARE_EPISODES=${COMPARE_EPISODES:-20}
mkdir -p results
for run in policy-ppo policy-ppo-lag policy-ppo-lag-shield policy-cpo policy-ppo-shield \
    policy-ppo-lag-scratch policy-ppo-lag-d30 policy-ppo-lag-d50-g099 \
    policy-raster-ppo-lag policy-raster-ppo-shield policy-raster-ppo-lag-shield \
    policy-ppo-lag-shield-s11 policy-ppo-lag-shield-s12; do
    [ -d "$RUNS/$run" ] || continue
    "$WAYGUARD" plot "$RUNS/$run" > /dev/null
    mkdir -p "results/policy-runs/$run"
    for f in curves.csv curves.png config.toml command.txt run.json; do
        if [ -f "$RUNS/$run/$f" ]; then cp "$RUNS/$run/$f" "results/policy-runs/$run/"; fi
    done
done
"$WAYGUARD" eval ablation --scenario mixed --episodes "$ABLATION_EPISODES" --seed 1 \
    --policy heuristic=heuristic \
    --policy ppo="$RUNS/policy-ppo/policy.safetensors" \
    --policy ppo-lag="$RUNS/policy-ppo-lag/policy.safetensors" \
    --policy ppo+shield="$RUNS/policy-ppo-shield/policy.safetensors" \
    --policy ppo-lag+shield="$RUNS/policy-ppo-lag-shield/policy.safetensors" \
    --policy cpo="$RUNS/policy-cpo/policy.safetensors" \
    --out results/ablation.md
# The heuristic and the shipped policy alone (the other variants' runs need not be at hand),
# with the current shield and simulator (README: what sessions 11 to 13 changed).
"$WAYGUARD" eval ablation --scenario mixed --episodes "$ABLATION_EPISODES" --seed 1 \
    --policy heuristic=heuristic \
    --policy ppo-lag+shield=models/policy/policy.safetensors \
    --out results/ablation-shipped.md
# The multi-input (raster) policies: PPO from scratch (models/policy-raster-ppo, update 220),
# and the PPO-Lagrangian, PPO + shield and PPO-Lagrangian + shield fine-tunes trained from it
# (README: training recipe).
"$WAYGUARD" eval ablation --scenario mixed --episodes "$RASTER_EPISODES" --seed 1 \
    --policy heuristic=heuristic \
    --policy raster-ppo=models/policy-raster-ppo/policy.safetensors \
    --policy raster-ppo-lag="$RUNS/policy-raster-ppo-lag/policy.safetensors" \
    --policy raster-ppo+shield="$RUNS/policy-raster-ppo-shield/policy.safetensors" \
    --policy raster-ppo-lag+shield="$RUNS/policy-raster-ppo-lag-shield/policy.safetensors" \
    --out results/ablation-raster.md
"$WAYGUARD" eval policy --model "$RUNS/policy-raster-ppo-lag/policy.safetensors" \
    --episodes "$POLICY_EPISODES" --seed 1 --shield gt \
    --out results/policy-raster-lag-privileged.md
"$WAYGUARD" eval policy --model "$RUNS/policy-raster-ppo-lag-shield/policy.safetensors" \
    --episodes "$POLICY_EPISODES" --seed 1 --shield gt \
    --ship "$RUNS/policy-raster-ppo-lag-shield/f16" \
    --out results/policy-raster-privileged.md
# The vector and raster PPO-Lagrangian + shield on learned observations, side by side (ONNX
# Runtime: `pip install onnxruntime`; about 11 decisions/s, flex about 3).
"$WAYGUARD" eval policy --model models/policy/policy.safetensors \
    --episodes "$COMPARE_EPISODES" --seed 1 --obs learned --shield pipeline --runtime onnx \
    --out results/policy-vector-learned.md
"$WAYGUARD" eval policy --model "$RUNS/policy-raster-ppo-lag-shield/policy.safetensors" \
    --episodes "$COMPARE_EPISODES" --seed 1 --obs learned --shield pipeline --runtime onnx \
    --out results/policy-raster-learned.md
# Shipping rewrites the manifest; its lineage (the three training runs the policy comes
# from, written by hand when it was first shipped) is carried over.
cp models/policy/manifest.json "${TMPDIR:-/tmp}/policy-manifest-before.json"
"$WAYGUARD" eval policy --model "$RUNS/policy-ppo-lag-shield/policy.safetensors" \
    --episodes "$POLICY_EPISODES" --seed 1 --shield gt \
    --ship models/policy --manifest-from "$RUNS/policy-ppo-lag-shield" \
    --out results/policy-privileged.md
python3 - "${TMPDIR:-/tmp}/policy-manifest-before.json" models/policy/manifest.json <<'PY'
import json, sys
before, after = (json.load(open(p)) for p in sys.argv[1:])
for key in ("lineage", "training_code_commit"):
    if key in before:
        after[key] = before[key]
json.dump(after, open(sys.argv[2], "w"), indent=2)
PY
"$WAYGUARD" eval policy --model models/policy/policy.safetensors \
    --episodes "$LEARNED_EPISODES" --seed 1 --obs learned --shield pipeline \
    --out results/policy-learned.md
"$WAYGUARD" eval policy --model heuristic \
    --episodes "$LEARNED_EPISODES" --seed 1 --obs learned --shield pipeline \
    --out results/heuristic-learned.md

#!/usr/bin/env bash
# The safe-RL results in results/: table 5.7 (every trained variant, the heuristic planner and
# CPO, each with and without the shield at deployment) and table 5.4 for the shipped
# PPO-Lagrangian + shield policy (privileged observations with the ground-truth shield, and
# learned observations through the deployed pipeline), all on evaluation seed 1, which no
# training run draws from. Also ships the policy (models/policy/ with its manifest).
#
# RUNS holds the run directories of `wayguard train policy` (docs/rl.md, "Training recipe"); each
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
    policy-map-ppo policy-map-ppo-lag policy-map-ppo-lag-shield policy-map-cpo \
    policy-ppo-lag-scratch policy-ppo-lag-d30 policy-ppo-lag-d50-g099 \
    policy-raster-ppo-lag policy-raster-ppo-shield policy-raster-ppo-lag-shield \
    policy-ppo-lag-shield-at-0e34082 policy-ppo-lag-shield-at-d6f8b21; do
    [ -d "$RUNS/$run" ] || continue
    "$WAYGUARD" plot "$RUNS/$run" > /dev/null
    mkdir -p "results/policy-runs/$run"
    for f in curves.csv curves.png config.toml command.txt run.json; do
        if [ -f "$RUNS/$run/$f" ]; then cp "$RUNS/$run/$f" "results/policy-runs/$run/"; fi
    done
done
# Table 5.7: the trained variants of each observation (scripts/train-policies.sh), with and
# without the shield at deployment; the classical planner with the vector ones.
"$WAYGUARD" eval ablation --scenario mixed --episodes "$ABLATION_EPISODES" --seed 1 \
    --policy heuristic=heuristic \
    --policy ppo="$RUNS/policy-ppo/policy.safetensors" \
    --policy ppo-lag="$RUNS/policy-ppo-lag/policy.safetensors" \
    --policy ppo+shield="$RUNS/policy-ppo-shield/policy.safetensors" \
    --policy ppo-lag+shield="$RUNS/policy-ppo-lag-shield/policy.safetensors" \
    --policy cpo="$RUNS/policy-cpo/policy.safetensors" \
    --out results/ablation.md
"$WAYGUARD" eval ablation --scenario mixed --episodes "$ABLATION_EPISODES" --seed 1 \
    --policy map-ppo="$RUNS/policy-map-ppo/policy.safetensors" \
    --policy map-ppo-lag="$RUNS/policy-map-ppo-lag/policy.safetensors" \
    --policy map-ppo-lag+shield="$RUNS/policy-map-ppo-lag-shield/policy.safetensors" \
    --policy map-cpo="$RUNS/policy-map-cpo/policy.safetensors" \
    --out results/ablation-map.md
# The multi-input (raster) policies: PPO from scratch (models/policy-raster-ppo, update 220),
# and the PPO-Lagrangian, PPO + shield and PPO-Lagrangian + shield fine-tunes trained from it
# (docs/rl.md, "Training recipe").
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
# The raster PPO-Lagrangian + shield on learned observations (ONNX Runtime: `pip install
# onnxruntime`; about 11 decisions/s, flex about 3).
"$WAYGUARD" eval policy --model "$RUNS/policy-raster-ppo-lag-shield/policy.safetensors" \
    --episodes "$COMPARE_EPISODES" --seed 1 --obs learned --shield pipeline --runtime onnx \
    --out results/policy-raster-learned.md
# Ships the vector-map PPO-Lagrangian + shield (table 5.4, privileged observations and the
# ground-truth shield), then writes its lineage (the three runs it comes from) into the
# manifest from their run directories.
SHIPPED=policy-map-ppo-lag-shield
"$WAYGUARD" eval policy --model "$RUNS/$SHIPPED/policy.safetensors" \
    --episodes "$POLICY_EPISODES" --seed 1 --shield gt \
    --ship models/policy --manifest-from "$RUNS/$SHIPPED" \
    --out results/policy-privileged.md
python3 - models/policy/manifest.json "$RUNS" policy-map-ppo policy-map-ppo-lag "$SHIPPED" <<'PY'
import csv, json, sys
manifest, runs, names = sys.argv[1], sys.argv[2], sys.argv[3:]
lineage = []
for name in names:
    root = f"{runs}/{name}"
    last = list(csv.DictReader(open(f"{root}/curves.csv")))[-1]
    state = json.load(open(f"{root}/checkpoint/state.json"))
    lineage.append({
        "run": name,
        "command": open(f"{root}/command.txt").read().strip(),
        "git_commit": json.load(open(f"{root}/run.json"))["git_commit"],
        "updates": int(last["update"]),
        "decisions": int(last["env_steps"]),
        "wall_s": state["wall_s"],
    })
m = json.load(open(manifest))
m["lineage"] = lineage
json.dump(m, open(manifest, "w"), indent=2)
PY
# The shipped policy and the classical planner on learned observations through the deployed
# pipeline.
"$WAYGUARD" eval policy --model models/policy/policy.safetensors \
    --episodes "$COMPARE_EPISODES" --seed 1 --obs learned --shield pipeline --runtime onnx \
    --out results/policy-learned.md
"$WAYGUARD" eval policy --model heuristic \
    --episodes "$LEARNED_EPISODES" --seed 1 --obs learned --shield pipeline \
    --out results/heuristic-learned.md

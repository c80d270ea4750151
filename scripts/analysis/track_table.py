#!/usr/bin/env python3
"""results/track.md from the JSON files scripts/track-results.sh writes: each row's policy
and scenario with the tracker, without it (copy-last alone) and, for the random policy,
unshielded, on the same episodes."""
import json
import sys
from pathlib import Path

out, perception = Path(sys.argv[1]), sys.argv[2]

def pct(rate, ci):
    return f"{100 * rate:.1f} ({100 * ci[0]:.1f}-{100 * ci[1]:.1f})"

rows = [
    ("ppo-mixed", "shipped policy", "mixed"),
    ("random-signalized", "random", "signalized-crossing"),
    ("random-unsignalized", "random", "unsignalized-crossing"),
    ("random-occluded", "random", "occluded-crossing"),
]
print("# The local world model in closed loop\n")
print(
    "Made by `scripts/track-results.sh` (evaluation seed 1, the deployed pipeline with the "
    f"learned observation and the pipeline shield, perception: {perception}). Each pair of "
    "rows runs the same episodes; *tracker* is the pipeline as shipped (the image forecast "
    "plus the world model's tracks), *copy-last* the same pipeline with `[tracker] enabled = "
    "false`. Rates are % with 95 % Wilson intervals.\n"
)
print(
    "| policy | scenario | forecast | episodes | success % | collision episodes % | "
    "vehicle-collision episodes % | walker contacts | of them out of view | "
    "shield interventions % |"
)
print("|---|---|---|---|---|---|---|---|---|---|")
for name, policy, scenario in rows:
    for forecast in ["tracker", "copy-last", "unshielded"]:
        f = out / (
            f"{name}-unshielded.json"
            if forecast == "unshielded"
            else f"{name}-{forecast}-{perception}.json"
        )
        if not f.is_file():
            continue
        d = json.loads(f.read_text())
        sh = d.get("shield") or {}
        contacts = sh.get("walker_contacts", "-")
        out_of_view = sh.get("walker_contacts_out_of_view", "-")
        interventions = (
            f"{100 * sh['intervention_rate']:.1f}" if "intervention_rate" in sh else "-"
        )
        print(
            f"| {policy} | {scenario} | {forecast} | {d['episodes']} | "
            f"{pct(d['success_rate'], d['success_rate_ci95'])} | "
            f"{pct(d['collision_episode_rate'], d['collision_episode_rate_ci95'])} | "
            f"{pct(d['vehicle_collision_episode_rate'], d['vehicle_collision_episode_rate_ci95'])} | "
            f"{contacts} | {out_of_view} | {interventions} |"
        )

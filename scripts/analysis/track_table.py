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

for row, title in [
    ("tracking-mixed", "Tracking, prediction and memory"),
    ("danger-unsignalized", "Vehicle danger per action"),
]:
    md = out / f"{row}.md"
    if md.is_file():
        print(f"\n## {title}\n")
        print(md.read_text().strip())

runs = sorted(out.glob("latency-*.json"))
if runs:
    print("\n## Cost\n")
    print(
        "`wayguard bench guide --perception ground-truth --frames 200 --seed 3` "
        "(signalized-crossing, 512x260), alternating runs with and without the tracker on an "
        "otherwise idle machine; the forecast stage holds the tracker (measurements, update, "
        "forecast discs), the shield stage marks its discs.\n"
    )
    print("| run | forecast stage p50 / p95 / max ms | shield p50 ms | end to end p50 / p95 ms |")
    print("|---|---|---|---|")
    for f in runs:
        d = json.loads(f.read_text())
        fc, sh = d["stages"]["forecast"], d["stages"]["shield"]
        print(
            f"| {f.stem.removeprefix('latency-')} | {fc['p50_ms']:.2f} / {fc['p95_ms']:.2f} / "
            f"{fc['max_ms']:.2f} | {sh['p50_ms']:.2f} | {d['p50_ms']:.2f} / {d['p95_ms']:.2f} |"
        )

#!/usr/bin/env bash
# A behaviour fingerprint of the whole system: a fixed set of deterministic commands whose
# outputs (JSON reports and images) are hashed into one file. A change that should leave
# behaviour alone (a refactor, a crate split) must leave the fingerprint byte-identical:
#
#   scripts/fingerprint.sh DIR_BEFORE     # on the old commit
#   scripts/fingerprint.sh DIR_AFTER      # on the new one
#   diff DIR_BEFORE/sha256.txt DIR_AFTER/sha256.txt && echo identical
#
# What it covers: `sim run` on every scenario with the heuristic planner, the shipped policy (with
# and without the ground-truth shield), the shield ablation of both, a top-down snapshot and a
# head-camera frame, `dataset gen` (every PNG and sidecar of a small folder), `eval perception` of
# the shipped network on that folder and its instance branch against the targets (`vision
# show-targets`), two closed-loop episodes of the deployed pipeline, the first decisions of a `demo`
# episode with the shipped network (frames, map, cues, audio), `guide` on that folder's frames as
# recorded footage and `infer perception` on them (overlays, label images, COCO panoptic), a
# few steps of each trainer: perception from the shipped weights, the policy by PPO-Lagrangian
# and by CPO, the ConvGRU forecaster on a few sequences (weights as tensors, curves, the agent's
# state) with `eval forecast` of the latter, and the forecaster and a policy shipped into a
# models folder (`--ship`: the placed weights, the scores and the manifests). Timings are
# not behaviour, so the timing fields (`*_ms`, `*_us`, `wall*`, `timings`) are dropped from the
# JSON before hashing, and the Markdown summaries of `demo` and `guide` (latency tables) are left
# out; `bench` commands, which report only timings, are left out.
# MODELS names the models folder (default models/), so a fingerprint can be taken of a fixed
# copy of the weights while a training leg ships new ones.
set -euo pipefail
cd "$(dirname "$0")/.."
WAYGUARD=${WAYGUARD:-target/release/wayguard}
MODELS=${MODELS:-models}
out=${1:?give an output folder}
mkdir -p "$out"
out=$(cd "$out" && pwd)

# JSON without its timing fields, keys sorted, so that only behaviour is compared.
behaviour() {
    python3 -c '
import json, re, sys
TIMING = re.compile(r"(_ms|_us)(_|$)|_s$|^(wall|timings|elapsed|seconds|ms|us)")
def strip(v):
    if isinstance(v, dict):
        return {k: strip(x) for k, x in v.items() if not TIMING.search(k)}
    if isinstance(v, list):
        return [strip(x) for x in v]
    return v
text = sys.stdin.read()
docs = [json.loads(line) for line in text.splitlines() if line.strip()] if "\n{" in text else [json.loads(text)]
for d in docs:
    print(json.dumps(strip(d), sort_keys=True))
'
}

policy=$MODELS/policy/policy.safetensors
for scenario in crowded-sidewalk signalized-crossing unsignalized-crossing occluded-crossing mixed; do
    "$WAYGUARD" sim run --json --scenario "$scenario" --episodes 6 --seed 7 --policy heuristic \
        | behaviour >"$out/sim-run-$scenario-heuristic.json"
    "$WAYGUARD" sim run --json --scenario "$scenario" --episodes 6 --seed 7 --policy "$policy" \
        | behaviour >"$out/sim-run-$scenario-policy.json"
done
"$WAYGUARD" sim run --json --scenario mixed --episodes 6 --seed 7 --policy "$policy" --shield gt \
    --audit "$out/sim-run-mixed-policy-shield-audit.jsonl" \
    | behaviour >"$out/sim-run-mixed-policy-shield.json"
"$WAYGUARD" eval ablation --json --policy planner=heuristic --policy shipped="$policy" \
    --scenario mixed --episodes 3 --seed 7 --out "$out/ablation.md" | behaviour >"$out/ablation.json"
"$WAYGUARD" sim snapshot --json --scenario mixed --seed 7 --steps 30 --crop-m 30 \
    --out "$out/snapshot.png" >/dev/null
"$WAYGUARD" sim camera --json --scenario mixed --seed 7 --steps 10 --out "$out/camera.png" >/dev/null

data=$out/dataset
rm -rf "$data"
"$WAYGUARD" dataset gen --scenario mixed --frames 12 --size 256x130 --every 10 --per-sequence 3 \
    --val-every 1 --seed 7 --out "$data" >/dev/null
"$WAYGUARD" eval perception --json --model "$MODELS/perception/perception.safetensors" \
    --data "$data" --split val --replicates 20 | behaviour >"$out/eval-perception.json"
"$WAYGUARD" vision show-targets --json --data "$data" --split val --frames 2 --size 256x130 \
    --model "$MODELS/perception/perception.safetensors" --out "$out/targets.png" \
    | python3 -c 'import json, sys; d = json.load(sys.stdin); d.pop("out"); print(json.dumps(d))' \
    | behaviour >"$out/targets.json"
"$WAYGUARD" eval policy --json --obs learned --shield pipeline --perception ground-truth \
    --model "$policy" --models "$MODELS" --scenario mixed --episodes 2 --seed 7 --threads 1 \
    | behaviour >"$out/eval-policy-pipeline.json"
frames=$out/guide-frames
mkdir -p "$frames"
cp "$data"/leftImg8bit/val/*/*.png "$frames"/
# Every frame processed, whatever it costs: the real-time rule drops frames by wall time.
printf '[pipeline]\nreal_time = false\n' >"$out/offline.toml"
"$WAYGUARD" demo --scenario signalized-crossing --seed 7 --max-decisions 8 --perception learned \
    --runtime flex --models "$MODELS" --guide-config "$out/offline.toml" --out "$out/demo" >/dev/null
"$WAYGUARD" guide --frames "$frames" --runtime flex --models "$MODELS" --out "$out/guide" >/dev/null
"$WAYGUARD" infer perception --model "$MODELS/perception/perception.safetensors" \
    --input "$frames" --size 256x130 --out "$out/infer" >/dev/null
rm -f "$out/demo/summary.md" "$out/guide/summary.md"

# Trainers: weights compared as tensors (a safetensors header's metadata order is not fixed),
# curves without their steps_per_s column, and no run.json (it holds the start time).
tensors() {
    python3 -c '
import hashlib, json, struct, sys
b = open(sys.argv[1], "rb").read()
n = struct.unpack("<Q", b[:8])[0]
header = json.loads(b[8:8 + n])
print(json.dumps(header, sort_keys=True))
print(hashlib.sha256(b[8 + n:]).hexdigest())
' "$1"
}
curves() {
    python3 -c '
import csv, sys
rows = list(csv.reader(open(sys.argv[1])))
drop = rows[0].index("steps_per_s")
for r in rows:
    print(",".join(x for i, x in enumerate(r) if i != drop))
' "$1"
}
# A copy of the config $1 at $2 with the lines `key = ...` of each KEY=VALUE that follows set
# to that value (every key must be there).
with_fields() {
    python3 - "$@" <<'PY'
import re, sys
source, target, *fields = sys.argv[1:]
s = open(source).read()
for field in fields:
    key, value = field.split("=", 1)
    s, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", s, flags=re.M)
    assert n >= 1, key
open(target, "w").write(s)
PY
}
train=$out/train
mkdir -p "$train"
"$WAYGUARD" dataset gen --scenario mixed --frames 8 --size 256x130 --every 10 --per-sequence 4 \
    --val-every 0 --seed 8 --out "$train/data" >/dev/null
with_fields configs/perception-leg.toml "$train/perception.toml" \
    init="\"$MODELS/perception/perception.safetensors\"" train="[\"$train/data\"]" \
    val="\"$data\"" val_frames=4 steps=4 batch_size=2 warmup_steps=1 checkpoint_every=2 \
    val_every=2
# One resolution: the first.
python3 - "$train/perception.toml" <<'PY'
import sys
s = open(sys.argv[1]).read()
open(sys.argv[1], "w").write(s[: s.index("[[resolution]]", s.index("[[resolution]]") + 1)])
PY
"$WAYGUARD" train perception --config "$train/perception.toml" --run-dir "$train/perception" \
    >/dev/null 2>&1
tensors "$train/perception/best.safetensors" >"$train/perception-best.txt"
curves "$train/perception/curves.csv" >"$train/perception-curves.csv"
cp "$train/perception/validation.jsonl" "$train/perception-validation.jsonl"
sed 's/^total_steps = 1_000_000$/total_steps = 4096/' configs/policy.toml >"$train/policy.toml"
grep -q '^total_steps = 4096$' "$train/policy.toml"
for algo in ppo-lag cpo; do
    "$WAYGUARD" train policy --config "$train/policy.toml" --algo "$algo" \
        --run-dir "$train/policy-$algo" >/dev/null 2>&1
    tensors "$train/policy-$algo/policy.safetensors" >"$train/policy-$algo-weights.txt"
    curves "$train/policy-$algo/curves.csv" >"$train/policy-$algo-curves.csv"
    cp "$train/policy-$algo/checkpoint/agent.json" "$train/policy-$algo-agent.json"
done
"$WAYGUARD" dataset gen-seq --scenario mixed --sequences 4 --size 128x64 --seed 9 --semantic \
    --instances --out "$train/seq-train" >/dev/null
"$WAYGUARD" dataset gen-seq --scenario mixed --sequences 3 --size 128x64 --seed 10 --semantic \
    --instances --out "$train/seq-val" >/dev/null
for f in "$train"/seq-val/seq_*.safetensors; do
    tensors "$f" >"$train/$(basename "$f" .safetensors).txt"
done
with_fields configs/forecast.toml "$train/forecast.toml" train="\"$train/seq-train\"" \
    val="\"$train/seq-val\"" val_sequences=2 steps=4 batch_size=2 warmup_steps=1 \
    checkpoint_every=2 val_every=2
"$WAYGUARD" train forecast --config "$train/forecast.toml" --run-dir "$train/forecast" \
    >/dev/null 2>&1
tensors "$train/forecast/best.safetensors" >"$train/forecast-best.txt"
curves "$train/forecast/curves.csv" >"$train/forecast-curves.csv"
"$WAYGUARD" eval forecast --json --model "$train/forecast/best.safetensors" \
    --data "$train/seq-val" --oracle | behaviour >"$train/eval-forecast.json"
# Shipping: the forecaster (its threshold tuned on the validation sequences) and a trained
# policy placed in a models folder, scored from there, with their manifests; weights as
# tensors, the manifests with this folder's name replaced and without the command line and the
# commit they were shipped at (which name the checkout, not behaviour).
unnamed() {
    python3 -c '
import json, sys
out = sys.argv[1]
def clean(v):
    if isinstance(v, dict):
        return {k: clean(x) for k, x in v.items() if k not in ("command", "shipped_at_commit")}
    if isinstance(v, list):
        return [clean(x) for x in v]
    return v.replace(out, "OUT") if isinstance(v, str) else v
print(json.dumps(clean(json.load(sys.stdin))))
' "$out"
}
ship=$train/ship
mkdir -p "$ship/forecast" "$ship/policy"
"$WAYGUARD" eval forecast --json --model "$train/forecast/best.safetensors" \
    --data "$train/seq-val" --tune-threshold "$train/seq-val" --ship "$ship/forecast" \
    | unnamed | behaviour >"$train/ship-forecast.json"
tensors "$ship/forecast/forecast.safetensors" >"$train/ship-forecast-weights.txt"
unnamed <"$ship/forecast/manifest.json" | behaviour >"$train/ship-forecast-manifest.json"
"$WAYGUARD" eval policy --json --model "$train/policy-ppo-lag/policy.safetensors" \
    --scenario mixed --episodes 4 --seed 7 --shield gt --ship "$ship/policy" \
    | unnamed | behaviour >"$train/ship-policy.json"
tensors "$ship/policy/policy.safetensors" >"$train/ship-policy-weights.txt"
unnamed <"$ship/policy/manifest.json" | behaviour >"$train/ship-policy-manifest.json"
# The generated configs name this folder, so they are no behaviour either.
rm -rf "$train/data" "$train/perception" "$train/policy-ppo-lag" "$train/policy-cpo" \
    "$train/seq-train" "$train/seq-val" "$train/forecast" "$train/perception.toml" \
    "$train/policy.toml" "$train/forecast.toml" "$ship"

# One line per output file, in a fixed order, paths relative to the folder.
(cd "$out" && find . -type f ! -name sha256.txt | LC_ALL=C sort | xargs sha256sum) >"$out/sha256.txt"
echo "$(wc -l <"$out/sha256.txt") files hashed into $out/sha256.txt"

#!/usr/bin/env python3
"""Checks an ONNX export of the wayguard panoptic network against wayguard's own forward pass.

Usage:  python3 scripts/check_onnx.py net.onnx net.onnx.check.safetensors
Needs:  pip install onnxruntime numpy safetensors

`wayguard vision export-onnx --out net.onnx` writes both files: the check file holds a test
input and the outputs wayguard's (batch-norm-folded) network gives for it. This script runs the
ONNX file in ONNX Runtime on the same input and prints the largest absolute difference per
output; it exits 1 when any exceeds the tolerance.
"""
import sys

import numpy as np
import onnxruntime as ort
from safetensors.numpy import load_file

TOLERANCE = 1e-3

model, check = sys.argv[1], sys.argv[2]
ref = load_file(check)
session = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
names = [o.name for o in session.get_outputs()]
outputs = session.run(names, {"image": ref["image"]})
worst = 0.0
for name, value in zip(names, outputs):
    diff = float(np.max(np.abs(value - ref[name])))
    scale = float(np.max(np.abs(ref[name])))
    worst = max(worst, diff)
    print(f"{name:9s} shape {tuple(value.shape)}  max |onnx - wayguard| = {diff:.2e} (max |value| {scale:.2e})")
print("OK" if worst <= TOLERANCE else f"FAIL: difference above {TOLERANCE}")
sys.exit(0 if worst <= TOLERANCE else 1)

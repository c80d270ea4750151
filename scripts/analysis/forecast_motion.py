#!/usr/bin/env python3
"""How predictable is the things' motion in `wayguard dataset gen-seq --instances` sequences?

Research diagnostics behind the findings of docs/forecast.md (not part of the binary; needs
numpy and safetensors). Each reads the first 200 sequences of DIR:

  floor DIR   The flow's motion loss (smooth L1, beta 1, every thing weighted alike, the
              targets of crates/forecast/src/data.rs) at zero flow and for extrapolations of
              each thing's observed centroid velocity over the last n observed frames, for
              one-step targets (`model.warp_from = "previous"`) and for the displacement since
              the last observed frame (`"last-observed"`).
  bounds DIR  Mean IoU (per sequence, both dynamic channels) of copy-last and of forecasts
              that shift each thing of the last observed frame: by its true displacement
              (true_shift), by k times its true first-step shift (cv_true1), by k times its
              true mean shift over the first 4 future steps (cv_true4), and by k times its
              velocity observed over the last n frames (cv_past{n}, at full and half speed).

Usage: scripts/analysis/forecast_motion.py floor|bounds DIR
"""
import glob
import sys

import numpy as np
from safetensors.numpy import load_file

MIN_AREA_RATIO = 0.5
LIMIT = 200


def stats(frame, w, h):
    out = {}
    for v in np.unique(frame):
        if v == 0:
            continue
        ys, xs = np.nonzero(frame == v)
        edge = xs.min() == 0 or ys.min() == 0 or xs.max() == w - 1 or ys.max() == h - 1
        out[v] = (len(xs), xs.mean(), ys.mean(), edge)
    return out


def backward_shift(sa, sb, v):
    """The flow target of crates/forecast/src/data.rs: centroid in a minus centroid in b."""
    if v not in sa or v not in sb:
        return None
    a, b = sa[v], sb[v]
    if a[3] or b[3] or min(a[0], b[0]) < MIN_AREA_RATIO * max(a[0], b[0]):
        return None
    return np.array([a[1] - b[1], a[2] - b[2]])


def smooth_l1(e, beta=1.0):
    e = np.abs(e)
    return np.where(e < beta, 0.5 * e * e / beta, e - beta / 2).sum()


def sequences(d):
    files = sorted(glob.glob(d + "/seq_*.safetensors"))[:LIMIT]
    if not files:
        sys.exit(f"{d}: no seq_*.safetensors files")
    for f in files:
        s = load_file(f)
        if "instances" not in s:
            sys.exit(f"{f}: no instance values (generate with `gen-seq --instances`)")
        yield s


def floor(d, past=16):
    losses = {}
    for s in sequences(d):
        inst = s["instances"]
        h, w = inst.shape[1:]
        st = [stats(f, w, h) for f in inst]
        last = past - 1
        for k in range(1, inst.shape[0] - last):
            for anchored in (False, True):
                a = last if anchored else last + k - 1
                for v in st[last + k]:
                    t = backward_shift(st[a], st[last + k], v)
                    if t is None:
                        continue
                    steps = k if anchored else 1
                    row = losses.setdefault(anchored, {})
                    row.setdefault("zero", []).append(smooth_l1(t))
                    for n in (1, 3, 6):
                        p = backward_shift(st[last - n], st[last], v)
                        vel = p / n if p is not None else np.zeros(2)
                        row.setdefault(f"past{n}", []).append(smooth_l1(t - steps * vel))
    for anchored, row in losses.items():
        name = "since the last observed frame" if anchored else "one step"
        zero = np.mean(row["zero"])
        parts = ", ".join(
            f"{m} {np.mean(v):.3f} ({100 * (1 - np.mean(v) / zero):+.0f} %)"
            for m, v in row.items()
            if m != "zero"
        )
        print(f"{name}: zero flow {zero:.3f}; observed velocity over n frames: {parts}")


def unpack(bits, w):
    return np.unpackbits(bits, axis=-1, bitorder="little")[..., :w].astype(bool)


def iou(a, b):
    u = (a | b).sum()
    return 1.0 if u == 0 else (a & b).sum() / u


def place(ids_frame, last, disp, scale):
    h, w = last.shape[1:]
    out = np.zeros_like(last)
    for iid, (dx, dy, ch) in disp.items():
        ys, xs = np.nonzero(ids_frame == iid)
        x = np.round(xs + dx * scale).astype(int)
        y = np.round(ys + dy * scale).astype(int)
        ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        out[ch, y[ok], x[ok]] = True
    return out


def bounds(d, past=16):
    acc = {}
    for s in sequences(d):
        inst = s["instances"]
        h, w = inst.shape[1:]
        masks = unpack(s["masks_bits"], w)
        last, li = masks[past - 1], inst[past - 1]
        ids = [i for i in np.unique(li) if i != 0]

        def centroid(t, i):
            ys, xs = np.nonzero(inst[t] == i)
            return (xs.mean(), ys.mean()) if len(xs) else None

        def channel(i):
            ys, xs = np.nonzero(li == i)
            return 0 if last[0, ys[0], xs[0]] else 1

        c_last = {i: centroid(past - 1, i) for i in ids}

        def velocity(t0, t1):
            """Per thing (dx, dy, channel) per step between frames t0 < t1."""
            out = {}
            for i in ids:
                a, b = centroid(t0, i), centroid(t1, i)
                ok = a is not None and b is not None
                n = t1 - t0
                out[i] = ((b[0] - a[0]) / n, (b[1] - a[1]) / n, channel(i)) if ok else (0, 0, channel(i))
            return out

        methods = {"cv_true1": velocity(past - 1, past), "cv_true4": velocity(past - 1, past + 3)}
        for n in (1, 3, 6, 10):
            methods[f"cv_past{n}"] = velocity(past - 1 - n, past - 1)
        for k in range(1, masks.shape[0] - past + 1):
            fut = masks[past - 1 + k]
            acc.setdefault("copy_last", []).append((k, iou(last, fut)))
            true = {
                i: (c[0] - c_last[i][0], c[1] - c_last[i][1], channel(i))
                for i in ids
                if (c := centroid(past - 1 + k, i)) is not None
            }
            acc.setdefault("true_shift", []).append((k, iou(place(li, last, true, 1), fut)))
            for name, vel in methods.items():
                acc.setdefault(name, []).append((k, iou(place(li, last, vel, k), fut)))
                if name.startswith("cv_past"):
                    half = place(li, last, vel, 0.5 * k)
                    acc.setdefault(name + "_half", []).append((k, iou(half, fut)))
    for name, v in acc.items():
        v = np.array(v)
        last_k = v[:, 0].max()
        print(
            f"{name:16s} mean IoU {v[:, 1].mean():.4f}  step 1 {v[v[:, 0] == 1, 1].mean():.3f}"
            f"  step {int(last_k)} {v[v[:, 0] == last_k, 1].mean():.3f}"
        )


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("floor", "bounds"):
        sys.exit(__doc__)
    {"floor": floor, "bounds": bounds}[sys.argv[1]](sys.argv[2])

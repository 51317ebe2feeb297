"""Trains the single-frame touch model (models/touch.onnx) on the real GelSight Mini recordings
(and on simulated grasps where their clips are there too: the figures come for each apart).

Labels (the recordings carry no touch labels; see models/MODEL_CARD.md, "Touch labels"):
for each video, frame 1 is the candidate reference (frame 0 is often a camera start-up frame).
The change of frame t against it is s_t, the 99th percentile over 5x5 blocks of the largest
per-channel absolute difference (0-255). A video is used when its first frames are steady
(s_t <= STEADY for t = 2..5) and it later shows a clear imprint (max s_t >= PRESSED): then the
first frames are taken as the untouched gel ("none": t = 1..5 while s_t <= STEADY) and every
frame with s_t >= PRESSED as "contact". Frames in between are left out (not clearly either).

Model: a small CNN on the 48x64 block-mean images (the input of server/perception/preprocess.rs)
of the frame and of the untouched reference; it decides contact against the reference, as the
live detector does (the reference is taken while the finger is open): what untouched gel looks
like differs between sensors and illuminations, so the frame alone does not tell contact well
(models/EXPERIMENTS.md). Evaluated with 4-fold cross-validation by object.

Usage:
  python models/train/train_touch.py --clips target/train/clips [--export models/touch.onnx] [--json F]
"""

import argparse
import json
import os
import sys
from collections import defaultdict

import numpy as np
import torch
from torch import nn

sys.path.insert(0, os.path.dirname(__file__))
from train_slip import SEED, object_folds, seed_everything, simulated  # noqa: E402

STEADY, PRESSED = 6.0, 30.0
NONE_FRAMES = 5


def change(a, ref):
    d = np.abs(a - ref).max(axis=1).reshape(len(a), -1)
    return np.percentile(d, 99, axis=1)


def labelled_frames(clips):
    """(object, image [3,48,64] in 0..1, reference [3,48,64], label) for every labelled frame."""
    index = json.load(open(f"{clips}/index.json"))
    out, used = [], 0
    for v in index:
        a = np.load(f"{clips}/{v['file']}").astype(np.float32) / 25.0  # block means, 0..255
        if len(a) < 8:
            continue
        s = change(a, a[1])
        if s[2:6].max() > STEADY or s.max() < PRESSED:
            continue
        used += 1
        for t in range(1, NONE_FRAMES + 1):
            if s[t] <= STEADY:
                out.append((v["object"], a[t] / 255.0, a[1] / 255.0, 0.0))
        for t in np.nonzero(s >= PRESSED)[0]:
            out.append((v["object"], a[t] / 255.0, a[1] / 255.0, 1.0))
    return out, used


class TouchCNN(nn.Module):
    def __init__(self, width=16):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(6, width, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(width, width * 2, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(width * 2, width * 2, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(width * 2, 1))

    def forward(self, image, reference):
        return self.net(torch.cat([image - 0.4, 4.0 * (image - reference)], 1))


def train(frames, epochs=4, batch=64):
    model = TouchCNN()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3, weight_decay=1e-4)
    x = torch.from_numpy(np.stack([f[1] for f in frames]))
    r = torch.from_numpy(np.stack([f[2] for f in frames]))
    y = torch.tensor([f[3] for f in frames])
    # Balance the classes per batch: there are far more pressed frames than untouched ones.
    w = torch.where(y > 0.5, 0.5 / y.sum(), 0.5 / (1 - y).sum())
    g = torch.Generator().manual_seed(SEED)
    bce = nn.BCEWithLogitsLoss()
    for _ in range(epochs):
        for _ in range(len(frames) // batch):
            i = torch.multinomial(w, batch, replacement=True, generator=g)
            # Brightness / colour gain jitter, the same on frame and reference: sensors differ.
            gain = 1 + 0.1 * (torch.rand(batch, 3, 1, 1, generator=g) - 0.5)
            loss = bce(model(x[i] * gain, r[i] * gain).squeeze(1), y[i])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return model.eval()


def predict(model, frames):
    with torch.no_grad():
        x = torch.from_numpy(np.stack([f[1] for f in frames]))
        r = torch.from_numpy(np.stack([f[2] for f in frames]))
        return torch.sigmoid(model(x, r).squeeze(1)).numpy()


def scores(pred, y):
    tp = int(((pred >= 0.5) & (y > 0.5)).sum())
    tn = int(((pred < 0.5) & (y < 0.5)).sum())
    fp = int(((pred >= 0.5) & (y < 0.5)).sum())
    fn = int(((pred < 0.5) & (y > 0.5)).sum())
    n = tp + tn + fp + fn
    return {"images": n, "accuracy": (tp + tn) / n, "precision": tp / max(tp + fp, 1),
            "recall": tp / max(tp + fn, 1), "balanced_accuracy": (tp / max(tp + fn, 1) + tn / max(tn + fp, 1)) / 2,
            "none": tn + fp, "contact": tp + fn}


def scored(pred, ys, objs):
    """The pooled scores of held-out frames, with the accuracy's 95 % interval over objects."""
    rng = np.random.default_rng(SEED)
    by_obj = defaultdict(list)
    for i, o in enumerate(objs):
        by_obj[o].append(i)
    keys = sorted(by_obj)
    boot = []
    for _ in range(1000):
        idx = np.concatenate([by_obj[keys[k]] for k in rng.choice(len(keys), len(keys))])
        boot.append(scores(pred[idx], ys[idx])["accuracy"])
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {**scores(pred, ys), "accuracy_ci95": [float(lo), float(hi)]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", required=True)
    ap.add_argument("--folds", type=int, default=4)
    ap.add_argument("--export")
    ap.add_argument("--json")
    args = ap.parse_args()
    seed_everything(1)
    frames, used = labelled_frames(args.clips)
    objects = sorted({f[0] for f in frames})
    print(f"{used} videos qualify; {len(frames)} frames from {len(objects)} objects "
          f"({sum(f[3] < 0.5 for f in frames)} none, {sum(f[3] > 0.5 for f in frames)} contact)")
    fold_of = object_folds(objects, args.folds)
    pred, ys, objs = [], [], []
    for fold in range(args.folds):
        tr = [f for f in frames if fold_of[f[0]] != fold]
        te = [f for f in frames if fold_of[f[0]] == fold]
        model = train(tr)
        p = predict(model, te)
        y = np.array([f[3] for f in te])
        print(f"fold {fold}: {scores(p, y)}")
        pred.append(p)
        ys.append(y)
        objs += [f[0] for f in te]
    pred, ys, objs = np.concatenate(pred), np.concatenate(ys), np.array(objs)
    report = {}
    for domain in ("real", "sim"):
        part = np.array([simulated(o) == (domain == "sim") for o in objs])
        if part.any():
            report[domain] = scored(pred[part], ys[part], objs[part])
            print(f"pooled, {domain}: {report[domain]}")
    if args.json:
        json.dump({**report.get("real", {}), "by_domain": report, "videos": used}, open(args.json, "w"), indent=1)
    if args.export:
        model = train(frames)
        z = torch.zeros(1, 3, 48, 64)
        torch.onnx.export(model, (z, z), args.export, input_names=["image", "reference"],
                          output_names=["logit"], opset_version=17, dynamo=False)
        print(f"wrote {args.export}")


if __name__ == "__main__":
    main()

"""The paper-like slip model: a small TimeSformer (divided space-time attention) over a window of
recent frames, streamed frame by frame, with an ablation over its size like the seed paper's
Table I. Evaluated exactly like train_slip.py: 4-fold cross-validation split by object, the live
contact gate, slip gate and settle time; a video is `slip` if a slip event fires.

Input per frame (server/perception/preprocess.rs): the 320x240 frame averaged over 5x5 blocks
(48x64x3, /255) minus the same of the reference (the first frame of the grasp). The window holds
`frames` such images `stride` frames apart, ending at the current frame; positions before the
first frame are zeros (the reference itself). Labels are per video, so training is
multiple-instance: a soft maximum of the window logits over the frames in contact.

Usage:
  python models/train/train_timesformer.py --clips target/train/clips --features target/train/features.csv \
      [--config short-window] [--ablation [CONFIG ...]] [--export models/slip_timesformer.onnx] [--json F]
"""

import argparse
import json
import math
import os
import random
import sys
import time

import numpy as np
import onnx
import torch
from torch import nn

sys.path.insert(0, os.path.dirname(__file__))
from small_matmuls import unbatch_small_matmuls  # noqa: E402
from train_slip import (SEED, add_truth_argument, by_domain, contact_gate, first_alarm, framewise_loss, load,  # noqa: E402
                        load_truth, object_folds, result_row, scored, seed_everything, target, truth_of)

CONFIGS = {
    # name: frames, stride, patch, dim, depth, heads
    "base": dict(frames=8, stride=3, patch=8, dim=32, depth=2, heads=2),
    "short-window": dict(frames=4, stride=6, patch=8, dim=32, depth=2, heads=2),
    "wide": dict(frames=8, stride=3, patch=8, dim=64, depth=2, heads=4),
    # wide's width on short-window's clip: half wide's tokens, for a cost the fused pair can afford.
    "short-wide": dict(frames=4, stride=6, patch=8, dim=64, depth=2, heads=4),
    "shallow": dict(frames=8, stride=3, patch=8, dim=32, depth=1, heads=2),
    "short-shallow": dict(frames=4, stride=6, patch=8, dim=32, depth=1, heads=2),
    "coarse": dict(frames=8, stride=3, patch=16, dim=32, depth=2, heads=2),
    # As short-window, but each window frame minus the window's oldest frame instead of minus the
    # reference: motion over the last ~0.7 s only, blind to a reference that was already pressed.
    "short-motion": dict(frames=4, stride=6, patch=8, dim=32, depth=2, heads=2, against="window"),
}
H, W = 48, 64
WINDOWS_PER_VIDEO = 32
EPOCHS = 5


def layer_norm(x, w, b):
    # Written out (not nn.LayerNorm) so that the exported graph is plain arithmetic.
    m = x.mean(-1, keepdim=True)
    v = ((x - m) ** 2).mean(-1, keepdim=True)
    return (x - m) / torch.sqrt(v + 1e-5) * w + b


def softmax(x):
    # Written out too: tract's Softmax op runs row by row and was most of a frame's cost. And no
    # Exp node: tract evaluates Exp with libm's expf from plain (SSE) code right after its AVX
    # matrix kernels, which leave the AVX upper state set, and there each expf is many times
    # slower (the model card has the profile). For z <= 0,
    # exp(z) = sigmoid(z) / sigmoid(-z) is the same function, accurate to float rounding (the
    # denominator stays in [0.5, 1)), and tract runs Sigmoid with its own vectorised kernel.
    z = x - x.max(-1, keepdim=True).values
    e = torch.sigmoid(z) / torch.sigmoid(-z)
    return e / e.sum(-1, keepdim=True)


class Attention(nn.Module):
    def __init__(self, dim, heads):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)
        self.ln_w = nn.Parameter(torch.ones(dim))
        self.ln_b = nn.Parameter(torch.zeros(dim))

    def forward(self, x):  # x [B, N, D]; attends over N
        b, n, d = x.shape
        h = self.heads
        q, k, v = self.qkv(layer_norm(x, self.ln_w, self.ln_b)).reshape(b, n, 3, h, d // h).permute(2, 0, 3, 1, 4)
        a = softmax(q @ k.transpose(-1, -2) / math.sqrt(d // h))
        return x + self.out((a @ v).transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    """Divided space-time attention: time (each patch over the window), then space (within each
    frame), then an MLP."""

    def __init__(self, dim, heads):
        super().__init__()
        self.time = Attention(dim, heads)
        self.space = Attention(dim, heads)
        self.ln_w = nn.Parameter(torch.ones(dim))
        self.ln_b = nn.Parameter(torch.zeros(dim))
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(), nn.Linear(2 * dim, dim))

    def forward(self, x):  # [B, T, P, D]
        b, t, p, d = x.shape
        x = self.time(x.transpose(1, 2).reshape(b * p, t, d)).reshape(b, p, t, d).transpose(1, 2)
        x = self.space(x.reshape(b * t, p, d)).reshape(b, t, p, d)
        return x + self.mlp(layer_norm(x, self.ln_w, self.ln_b))


# Configuration keys that shape the model's input (see `windows`), not the model.
INPUT_KEYS = ("stride", "against")


def build(cfg):
    """The model of a configuration."""
    return TimeSformer(**{k: v for k, v in cfg.items() if k not in INPUT_KEYS})


class TimeSformer(nn.Module):
    def __init__(self, frames, patch, dim, depth, heads):
        super().__init__()
        self.frames, self.patch = frames, patch
        self.embed = nn.Conv2d(3, dim, patch, stride=patch)
        p = (H // patch) * (W // patch)
        self.pos = nn.Parameter(torch.zeros(1, 1, p, dim))
        self.time_pos = nn.Parameter(torch.zeros(1, frames, 1, dim))
        nn.init.normal_(self.pos, std=0.02)
        nn.init.normal_(self.time_pos, std=0.02)
        self.blocks = nn.ModuleList(Block(dim, heads) for _ in range(depth))
        self.ln_w = nn.Parameter(torch.ones(dim))
        self.ln_b = nn.Parameter(torch.zeros(dim))
        self.head = nn.Linear(dim, 1)

    def forward(self, clip):  # [B, T, 3, H, W], differences against the reference
        b, t = clip.shape[:2]
        x = self.embed(clip.reshape(b * t, 3, H, W) * 8.0)
        x = x.flatten(2).transpose(1, 2).reshape(b, t, -1, x.shape[1]) + self.pos + self.time_pos
        for blk in self.blocks:
            x = blk(x)
        # The newest frame's tokens, pooled, decide.
        return self.head(layer_norm(x[:, -1].mean(1), self.ln_w, self.ln_b))


def load_clips(clips_dir, keys):
    index = {(v["object"], v["grasp"], v["camera"]): v["file"] for v in json.load(open(f"{clips_dir}/index.json"))}
    out = {}
    for k in keys:
        a = np.load(f"{clips_dir}/{index[k]}").astype(np.float32) / (25.0 * 255.0)
        out[k] = torch.from_numpy(a - a[0])  # against the reference: the grasp's first frame
    return out


def windows(diff, ends, cfg):
    """[len(ends), T, 3, H, W]: for each end frame, the window of cfg's `frames` frames `stride`
    apart, each minus the reference (`diff` already is), or with `against="window"` minus the
    window's oldest frame."""
    offs = torch.arange(cfg["frames"] - 1, -1, -1) * cfg["stride"]
    idx = torch.as_tensor(ends)[:, None] - offs[None, :]
    x = diff[idx.clamp(min=0)]
    x[idx < 0] = 0.0
    if cfg.get("against", "reference") == "window":
        x = x - x[:, :1]
    return x


def probabilities(model, diff, cfg, batch=256):
    with torch.no_grad():
        ends = np.arange(len(diff))
        out = [torch.sigmoid(model(windows(diff, ends[i:i + batch], cfg))[:, 0])
               for i in range(0, len(ends), batch)]
    return torch.cat(out).numpy()


def train(cfg, data, clips, seed=SEED):
    torch.manual_seed(seed)
    model = build(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-2)
    bce = nn.BCEWithLogitsLoss()
    rng = random.Random(seed)
    data = [d for d in data if d[2].any()]
    for _ in range(EPOCHS):
        rng.shuffle(data)
        for key, y, contact in data:
            frames_in = np.nonzero(contact)[0]
            truth = truth_of(key, len(contact))
            if truth is None:
                ends = np.sort(rng.sample(list(frames_in), min(WINDOWS_PER_VIDEO, len(frames_in))))
            else:
                # Per-frame truth: up to half the windows end on a frame that slides.
                sliding = [int(f) for f in frames_in if truth[f] > 0.5]
                picked = rng.sample(sliding, min(WINDOWS_PER_VIDEO // 2, len(sliding)))
                rest = [int(f) for f in frames_in if truth[f] <= 0.5]
                picked += rng.sample(rest, min(WINDOWS_PER_VIDEO - len(picked), len(rest)))
                ends = np.sort(np.asarray(picked))
            x = windows(clips[key], ends, cfg)
            x = x * (1 + 0.2 * (torch.rand(1, 1, 3, 1, 1) - 0.5))  # sensor gain jitter
            logits = model(x)[:, 0]
            if truth is None:
                z = logits * 4.0
                video = (torch.logsumexp(z, 0) - math.log(len(z))) / 4.0
                loss = bce(video[None], torch.tensor([y]))
            else:
                loss = framewise_loss(logits, torch.from_numpy(truth[ends]), torch.ones(len(ends), dtype=torch.bool))
            opt.zero_grad()
            loss.backward()
            opt.step()
    return model.eval()


def cross_validate(name, cfg, videos, clips, fold_of, threshold, held_out=None):
    """Object-held-out CV of one configuration over the folds `fold_of` (object -> fold): its
    result and rows. Each video's held-out per-frame probabilities go into `held_out` (a dict by
    video key) if one is given."""
    rows = []
    t0 = time.time()
    for fold in sorted(set(fold_of.values())):
        tr = [(k, *target(l, x)) for k, l, x in videos if fold_of[k[0]] != fold]
        model = train(cfg, tr, clips)
        for k, label, x in videos:
            if fold_of[k[0]] != fold:
                continue
            p = probabilities(model, clips[k], cfg)
            if held_out is not None:
                held_out[k] = p
            alarm = first_alarm(p, contact_gate(x[:, 0]), threshold)
            rows.append(result_row(k, label, alarm))
    report = {domain: scored(part) for domain, part in by_domain(rows)}
    params = sum(p.numel() for p in build(cfg).parameters())
    result = {"config": name, **cfg, "params": params, **report.get("real", {}), "by_domain": report,
              "train_s": time.time() - t0}
    print(json.dumps(result), flush=True)
    return result, rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", required=True)
    ap.add_argument("--features", required=True, help="eval features CSV: its contact_share drives the contact gate")
    ap.add_argument("--config", default="short-window", choices=sorted(CONFIGS),
                    help="the configuration to export (short-window: the best of the ablation)")
    ap.add_argument("--ablation", nargs="*", metavar="CONFIG",
                    help="cross-validate these configurations (all when none is named)")
    ap.add_argument("--folds", type=int, default=4)
    ap.add_argument("--threshold", type=float, default=0.5)
    ap.add_argument("--export")
    ap.add_argument("--skip-cv", action="store_true",
                    help="with --export: train the export only, without cross-validating --config first")
    ap.add_argument("--json")
    ap.add_argument("--probabilities", metavar="NPZ",
                    help="keep each configuration's held-out per-frame probabilities here, keyed "
                         "object/grasp/camera/CONFIG, with each video's fold (to rescore without retraining)")
    add_truth_argument(ap)
    args = ap.parse_args()
    seed_everything(int(os.environ.get("TRAIN_THREADS", "1")))
    _, videos = load(args.features)
    load_truth(args.truth, args.truth_weight)
    clips = load_clips(args.clips, [k for k, _, _ in videos])
    names = [args.config] if args.ablation is None else (args.ablation or sorted(CONFIGS))
    if args.skip_cv and args.ablation is None:
        names = []
    results, arrays = [], {}
    fold_of = object_folds([k[0] for k, _, _ in videos], args.folds)
    for n in names:
        if n not in CONFIGS:
            sys.exit(f"unknown configuration {n}; choose from {', '.join(sorted(CONFIGS))}")
        held_out = {}
        results.append(cross_validate(n, CONFIGS[n], videos, clips, fold_of, args.threshold, held_out)[0])
        if args.probabilities:
            for k, p in held_out.items():
                arrays["/".join(k) + "/" + n] = p
                arrays["/".join(k) + "/fold"] = np.asarray(fold_of[k[0]])
            np.savez_compressed(args.probabilities, **arrays)  # after each configuration
    if args.json:
        json.dump(results, open(args.json, "w"), indent=1)
    if args.export:
        cfg = CONFIGS[args.config]
        model = train(cfg, [(k, *target(l, x)) for k, l, x in videos], clips)
        x = torch.zeros(1, cfg["frames"], 3, H, W)
        torch.onnx.export(model, x, args.export, input_names=["clip"], output_names=["logit"],
                          opset_version=17, dynamo=False)
        onnx.save(unbatch_small_matmuls(onnx.load(args.export))[0], args.export)  # see small_matmuls.py
        with open(args.export.replace(".onnx", ".json"), "w") as f:
            json.dump({"frames": cfg["frames"], "stride": cfg["stride"], "block": 5}, f)
            f.write("\n")
        print(f"wrote {args.export}")
        write_reference(model, cfg, args.export.replace(".onnx", ".reference.csv"))


# The parity check of tests/models.rs: what PyTorch makes of each frame of this fixture clip (a
# box sliding out, 40 frames), streamed as live; tract must give the same.
FIXTURE = os.path.join(os.path.dirname(__file__), "../../tests/fixtures/gelsight/slip_set/blue_box/g02/camera_2.avi")


def write_reference(model, cfg, path):
    from prepare_clips import block_sums, decode
    a = block_sums(decode(FIXTURE)).astype(np.float32) / (25.0 * 255.0)
    p = probabilities(model, torch.from_numpy(a - a[0]), cfg)
    with open(path, "w") as f:
        f.write("frame,probability\n")
        for i, v in enumerate(p):
            f.write(f"{i},{v:.6f}\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

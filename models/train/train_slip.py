"""Trains the slip model on per-frame marker/contact features and evaluates it the way the live
detector runs: object-held-out cross-validation, streaming decisions with the controller's gates.

Input: the CSV of `sixthfinger eval features --dataset DIR --out FILE` (one row per frame, the
features of server/perception/features.rs). Model: a causal GRU over the standardised features,
one slip probability per frame; trained with a multiple-instance loss, since the labels are per
grasp and the frame where slip starts is not marked: a slip video must have some frame with a high
probability, a stable video none.

Evaluation mirrors `sixthfinger eval slip` through slip_gate.py (the service's gates, their constants
from models/slip_gate.json): the contact gate over the touch baseline's changed share, the slip gate
and the settle time before a slip event counts; a video is `slip` if an event fires.

Usage:
  python models/train/train_slip.py --features target/train/features.csv [--export models/slip.onnx]
Seeded; prints per-fold and pooled metrics with bootstrap 95 % intervals.
"""

import argparse
import csv
import json
import os
import random
from collections import defaultdict

import numpy as np
import torch
from torch import nn

import slip_gate
from slip_gate import FEATURE_NAMES, first_alarm, sure_frames

SEED = 7


def load(path):
    videos = defaultdict(list)
    meta = {}
    with open(path) as f:
        r = csv.reader(f)
        header = next(r)
        names = header[5:]
        for column, name in FEATURE_NAMES.items():
            assert names[column] == name, f"{path}: feature {column} is {names[column]}, the sure rule reads {name}"
        for row in r:
            key = (row[0], row[1], row[2])
            meta[key] = row[3]
            videos[key].append([float(x) for x in row[5:]])
    keys = sorted(videos)
    return names, [(k, meta[k], np.asarray(videos[k], dtype=np.float32)) for k in keys]


def member_seed(i):
    """The seed of an ensemble's `i`-th member (7, 1007, 2007, ...): member 0 is the single model."""
    return SEED + 1000 * i


def seed_everything(threads):
    """Seeds every generator the training uses and fixes torch's thread count."""
    random.seed(SEED)
    np.random.seed(SEED)
    torch.manual_seed(SEED)
    torch.set_num_threads(threads)


SIM_PREFIX = "sim_"


def simulated(obj):
    """Whether an object comes from the simulator's recordings (`eval closed-loop --record`)."""
    return obj.startswith(SIM_PREFIX)


# Per-frame ground truth of the simulated grasps, by video key: 1 where the object slid over the
# gel. Filled by `load_truth`; a video without it (every real one) trains by its grasp label alone.
TRUTH = {}
# What a video with per-frame truth weighs in the loss against a labelled one (`--truth-weight`).
TRUTH_WEIGHT = 1.0


def load_truth(datasets, weight=1.0):
    """Reads the ground truth of every recorded grasp of `datasets` (folders written by `eval
    closed-loop --record`: beside each video, `<grasp>.truth.csv`, whose `slipping` column is the
    simulator's truth) into TRUTH; those videos weigh `weight` in the loss."""
    global TRUTH_WEIGHT
    TRUTH_WEIGHT = weight
    for dataset in datasets or []:
        with open(os.path.join(dataset, "grasps.csv")) as f:
            for row in csv.DictReader(f):
                for camera in [c for c in row if c not in ("object", "grasp", "label") and row[c]]:
                    with open(os.path.join(dataset, os.path.splitext(row[camera])[0] + ".truth.csv")) as g:
                        slipping = [float(r["slipping"] == "1") for r in csv.DictReader(g)]
                    TRUTH[(row["object"], row["grasp"], camera)] = np.asarray(slipping, dtype=np.float32)


def add_truth_argument(ap):
    """`--truth DATASET` (repeatable), which every training script takes alike."""
    ap.add_argument("--truth", action="append", metavar="DATASET",
                    help="a folder of simulated grasps (eval closed-loop --record): its videos learn from "
                         "their per-frame ground truth")
    ap.add_argument("--truth-weight", type=float, default=1.0, metavar="W",
                    help="what each of those videos weighs in the loss against a real, labelled one")


def truth_of(key, n):
    """The per-frame truth of video `key` with `n` frames, or None where there is none."""
    t = TRUTH.get(key)
    if t is not None and len(t) != n:
        raise SystemExit(f"{'/'.join(key)}: {len(t)} frames of ground truth for {n} frames of features")
    return t


def framewise_loss(logits, truth, contact):
    """A video with per-frame truth: the mean cross-entropy of its slipping frames in contact and
    that of its other frames in contact, averaged, so that the few slipping frames weigh as much
    as the many still ones; times TRUTH_WEIGHT."""
    bce = nn.functional.binary_cross_entropy_with_logits
    pos, neg = contact & (truth > 0.5), contact & (truth <= 0.5)
    parts = [bce(logits[m], truth[m]) for m in (pos, neg) if m.any()]
    return TRUTH_WEIGHT * sum(parts) / len(parts)


def object_folds(objects, folds):
    """Object -> fold, the same for every script: the sorted real objects shuffled with the seed,
    and the simulated ones the same way on their own, so that adding simulated grasps leaves the
    real objects' folds as they were."""
    fold_of = {}
    for part in (sorted({o for o in objects if not simulated(o)}), sorted({o for o in objects if simulated(o)})):
        random.Random(SEED).shuffle(part)
        fold_of.update({o: i % folds for i, o in enumerate(part)})
    return fold_of


def by_domain(rows):
    """Result rows split into the real recordings' and the simulator's: every figure is reported
    for each on its own (`real` first; a set without simulated grasps has only `real`)."""
    real = [r for r in rows if not simulated(r["object"])]
    sim = [r for r in rows if simulated(r["object"])]
    return [(name, part) for name, part in (("real", real), ("sim", sim)) if part]


def contact_gate(share):
    """The live contact decision per frame, as an array (slip_gate.contact_gate)."""
    return np.asarray(slip_gate.contact_gate(share))


def target(label, x):
    """What a video teaches: its label as 1/0, and the live contact gate per frame (only frames in
    contact can carry it). `x` is the video's feature rows; column 0 is the contact share."""
    return 1.0 if label == "slip" else 0.0, contact_gate(x[:, 0])


def result_row(key, label, alarm):
    """One held-out video's result, the shape of `sixthfinger eval slip`'s `results`."""
    obj, grasp, camera = key
    return {"object": obj, "grasp": grasp, "camera": camera, "label": label,
            "predicted": alarm is not None, "first_alarm_frame": alarm}


class SlipGRU(nn.Module):
    def __init__(self, n_features, hidden=16):
        super().__init__()
        self.register_buffer("mean", torch.zeros(n_features))
        self.register_buffer("std", torch.ones(n_features))
        self.gru = nn.GRU(n_features, hidden, batch_first=True)
        self.head = nn.Linear(hidden, 1)

    def forward(self, x, h=None):
        y, h = self.gru((x - self.mean) / self.std, h)
        return self.head(y).squeeze(-1), h


class SlipEnsemble(nn.Module):
    """Several GRUs trained alike from different seeds, run side by side: a frame's probability is
    the mean of theirs. Exported as one model whose `state` is the members' states end to end,
    and whose `logit` is that mean probability's logit, so the service runs it like one GRU."""

    def __init__(self, members):
        super().__init__()
        self.members = nn.ModuleList(members)
        self.hidden = [m.gru.hidden_size for m in members]

    def forward(self, x, h=None):
        states = [None] * len(self.members) if h is None else torch.split(h, self.hidden, dim=-1)
        logits, next_states = [], []
        for member, state in zip(self.members, states):
            logit, next_state = member(x, state)
            logits.append(logit)
            next_states.append(next_state)
        p = torch.stack([torch.sigmoid(z) for z in logits]).mean(0).clamp(1e-6, 1 - 1e-6)
        return torch.log(p) - torch.log1p(-p), torch.cat(next_states, dim=-1)


def train(model, data, epochs=60, lr=5e-3, batch=32, seed=SEED):
    """Multiple-instance training on padded batches: only frames in contact can carry the label,
    and a video's score is a soft maximum of its frames' logits."""
    opt = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=1e-4)
    bce = nn.BCEWithLogitsLoss()
    data = [d for d in data if d[2].any()]
    rng = random.Random(seed)
    for _ in range(epochs):
        rng.shuffle(data)
        for i in range(0, len(data), batch):
            chunk = data[i:i + batch]
            t = max(len(x) for x, _, _, _ in chunk)
            x = np.zeros((len(chunk), t, chunk[0][0].shape[1]), dtype=np.float32)
            mask = np.zeros((len(chunk), t), dtype=bool)
            for k, (xi, _, ci, _) in enumerate(chunk):
                x[k, :len(xi)] = xi
                mask[k, :len(xi)] = ci
            logits, _ = model(torch.from_numpy(x))
            z = torch.where(torch.from_numpy(mask), logits * 4.0, torch.tensor(-1e4))
            counts = torch.from_numpy(mask.sum(1).astype(np.float32))
            video = (torch.logsumexp(z, 1) - torch.log(counts)) / 4.0
            y = torch.tensor([yi for _, yi, _, _ in chunk], dtype=torch.float32)
            # Videos with per-frame truth learn frame by frame; the others by their label.
            framed = [k for k, (_, _, _, ti) in enumerate(chunk) if ti is not None]
            if not framed:
                loss = bce(video, y)
            else:
                labelled = [k for k in range(len(chunk)) if k not in framed]
                losses = [bce(video[labelled], y[labelled]) * len(labelled)] if labelled else []
                for k in framed:
                    xi, _, ci, ti = chunk[k]
                    losses.append(framewise_loss(logits[k, :len(xi)], torch.from_numpy(ti), torch.from_numpy(ci)))
                loss = sum(losses) / len(chunk)
            opt.zero_grad()
            loss.backward()
            opt.step()


def fit(n_features, videos, hidden=16, seeds=1):
    """A GRU trained on `videos` ((key, label, features) triples), its input normalised by their
    frames: one fold's model, or the exported one. With `seeds` > 1, an ensemble of that many,
    the first exactly the single GRU that `seeds` = 1 gives (the others draw from their own seeds
    and leave the global generators where they were)."""
    allx = np.concatenate([x for _, _, x in videos])
    data = [(x, *target(label, x), truth_of(key, len(x))) for key, label, x in videos]

    def member(seed):
        model = SlipGRU(n_features, hidden)
        model.mean.copy_(torch.from_numpy(allx.mean(0)))
        model.std.copy_(torch.from_numpy(allx.std(0) + 1e-3))
        train(model, data, seed=seed)
        return model

    first = member(member_seed(0))
    if seeds == 1:
        return first
    others = []
    for i in range(1, seeds):
        with torch.random.fork_rng():
            torch.manual_seed(member_seed(i))
            others.append(member(member_seed(i)))
    return SlipEnsemble([first, *others])


def state_width(model):
    """The width of the `state` the exported model carries from frame to frame."""
    return sum(model.hidden) if isinstance(model, SlipEnsemble) else model.gru.hidden_size


def probabilities(model, x):
    with torch.no_grad():
        logits, _ = model(torch.from_numpy(x)[None])
    return torch.sigmoid(logits[0]).numpy()


def metrics(rows):
    slip = [r for r in rows if r["label"] == "slip"]
    stable = [r for r in rows if r["label"] == "stable"]
    recall = np.mean([r["predicted"] for r in slip]) if slip else 0.0
    fa = np.mean([r["predicted"] for r in stable]) if stable else 0.0
    return {"balanced_accuracy": (recall + 1 - fa) / 2, "slip_recall": recall, "false_alarm_rate": fa}


def grasp_metrics(rows):
    grasps = defaultdict(lambda: [None, False])
    for r in rows:
        g = grasps[(r["object"], r["grasp"])]
        g[0] = r["label"] == "slip"
        g[1] |= bool(r["predicted"])
    slip = [p for l, p in grasps.values() if l]
    stable = [p for l, p in grasps.values() if not l]
    return (np.mean(slip) + 1 - np.mean(stable)) / 2


def bootstrap(rows, n=1000):
    rng = np.random.default_rng(SEED)
    objects = sorted({r["object"] for r in rows})
    by_object = defaultdict(list)
    for r in rows:
        by_object[r["object"]].append(r)
    values = []
    for _ in range(n):
        pick = rng.choice(len(objects), len(objects))
        sample = [r for i in pick for r in by_object[objects[i]]]
        values.append(metrics(sample)["balanced_accuracy"])
    return np.percentile(values, [2.5, 97.5])


def scored(rows):
    """The pooled metrics of result rows, with the bootstrap interval and the grasp-level score."""
    m = metrics(rows)
    lo, hi = bootstrap(rows)
    return {**{k: float(v) for k, v in m.items()}, "balanced_accuracy_ci95": [float(lo), float(hi)],
            "grasp_balanced_accuracy": float(grasp_metrics(rows))}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--features", required=True)
    ap.add_argument("--folds", type=int, default=4)
    ap.add_argument("--threshold", type=float, default=0.5)
    ap.add_argument("--export")
    ap.add_argument("--json")
    ap.add_argument("--hidden", type=int, default=16, help="each GRU's width")
    ap.add_argument("--seeds", type=int, default=1,
                    help="an ensemble of this many GRUs from different seeds, their probabilities averaged")
    ap.add_argument("--skip-cv", action="store_true", help="export without cross-validating first")
    ap.add_argument("--probabilities", metavar="NPZ",
                    help="keep the held-out per-frame probabilities here, keyed object/grasp/camera/gru, with "
                         "each video's fold (fuse_slip.py --from reads them)")
    add_truth_argument(ap)
    args = ap.parse_args()
    # Two threads made the shipped models; beside another training, TRAIN_THREADS=1 is faster
    # (the matrices are tiny: the threads mostly wait on each other; models/README.md).
    threads = int(os.environ.get("TRAIN_THREADS", "2"))
    seed_everything(threads)
    names, videos = load(args.features)
    load_truth(args.truth, args.truth_weight)
    fold_of = object_folds([k[0] for k, _, _ in videos], args.folds)
    rows, held_out = [], {}
    for fold in range(0 if args.skip_cv else args.folds):
        tr = [v for v in videos if fold_of[v[0][0]] != fold]
        te = [v for v in videos if fold_of[v[0][0]] == fold]
        model = fit(len(names), tr, args.hidden, args.seeds)
        fold_rows = []
        for key, label, x in te:
            p = probabilities(model, x)
            alarm = first_alarm(p, contact_gate(x[:, 0]), args.threshold, sure=sure_frames(p, x))
            fold_rows.append(result_row(key, label, alarm))
        m = metrics(fold_rows)
        print(f"fold {fold}: {len(te)} videos, held-out objects {sorted({r['object'] for r in fold_rows})}")
        print(f"  balanced {m['balanced_accuracy']:.3f} recall {m['slip_recall']:.3f} false alarms {m['false_alarm_rate']:.3f}")
        rows += fold_rows
        for key, _, x in te:
            held_out["/".join(key) + "/gru"] = probabilities(model, x)
            held_out["/".join(key) + "/fold"] = np.asarray(fold)
    if args.probabilities:
        np.savez_compressed(args.probabilities, **held_out)
    report = {}
    for domain, part in by_domain(rows):
        d = scored(part)
        report[domain] = d
        print(f"pooled, {domain} ({len(part)} videos): balanced {d['balanced_accuracy']:.3f} "
              f"[{d['balanced_accuracy_ci95'][0]:.3f}, {d['balanced_accuracy_ci95'][1]:.3f}] recall "
              f"{d['slip_recall']:.3f} false alarms {d['false_alarm_rate']:.3f} "
              f"grasp balanced {d['grasp_balanced_accuracy']:.3f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({**report.get("real", {}), "by_domain": report, "results": rows}, f, indent=1, default=str)
    if args.export:
        # Seeded again, so that the exported model is the same with or without the folds first.
        seed_everything(threads)
        model = fit(len(names), videos, args.hidden, args.seeds)
        model.eval()
        x = torch.zeros(1, 1, len(names))
        h = torch.zeros(1, 1, state_width(model))
        torch.onnx.export(model, (x, h), args.export, input_names=["features", "state"],
                          output_names=["logit", "next_state"], opset_version=17, dynamo=False)
        print(f"wrote {args.export}")
        # The parity check of tests/slip_model.rs: the first 60 frames of the first video, their
        # features and what PyTorch makes of them; tract must give the same.
        (_, _, x0) = videos[0]
        p0 = probabilities(model, x0[:60])
        with open(args.export.replace(".onnx", ".reference.csv"), "w") as f:
            f.write(",".join(names + ["probability"]) + "\n")
            for row, p in zip(x0[:60], p0):
                f.write(",".join(f"{v:.5f}" for v in row) + f",{p:.6f}\n")


if __name__ == "__main__":
    main()

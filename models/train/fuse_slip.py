"""Would fusing the two learned slip models help? Cross-validates the feature GRU (train_slip.py)
and the clip transformer (train_timesformer.py, `short-window`) on the same object-held-out folds,
keeps both models' per-frame probabilities on the held-out videos, and scores each model alone and
a few fusions of the two, all through the live gates (contact gate, slip gate, settle time).

The GRU folds run first, exactly as train_slip.py runs them (same seed, same order), and the
transformer folds as train_timesformer.py does, so the two single-model rows reproduce those
scripts' figures. The fusions (mean, minimum, maximum of the two probabilities) are all scored on
the same folds: picking the best of them here is itself a choice made on the test folds, so read a
small gain as no gain.

Usage:
  python models/train/fuse_slip.py --clips target/train/clips --features target/train/features.csv [--json F]
      [--probabilities target/train/fusion_probabilities.npz] [--config short-window] [--gru-hidden 16]
      [--gru-seeds 1] [--clip-seeds 1]
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from train_slip import (add_truth_argument, by_domain, contact_gate, first_alarm, fit, load,  # noqa: E402
                        load_truth, member_seed, object_folds, probabilities, result_row, scored,
                        seed_everything, target)
import train_timesformer as tsf  # noqa: E402
from slip_gate import gru_is_sure, sure_frames  # noqa: E402

# Each fusion of the GRU's probabilities `g` and the clip transformer's `t` on a video whose
# frames' features are `x`.
FUSIONS = {
    "feature GRU alone": lambda g, t, x: g,
    "clip transformer alone": lambda g, t, x: t,
    # The fused detector: the mean, or the GRU's own rating where the GRU is sure (slip_fused.rs).
    "mean of the two": lambda g, t, x: np.where(gru_is_sure(g, x), g, (g + t) / 2),
    "both (minimum)": lambda g, t, x: np.minimum(g, t),
    "either (maximum)": lambda g, t, x: np.maximum(g, t),
}
# Where each fusion is sure of a frame on its own, as the service's detector of it is: the GRU
# alone (`model`) and the mean (`fused`) when the GRU is (slip_gate.sure_frames); the others never.
SURE = {
    "feature GRU alone": sure_frames,
    "mean of the two": sure_frames,
}


def sureness(name, g, x):
    """Per-frame sureness of fusion `name` (None: never sure), for slip_gate's `sure`, from the
    GRU's probabilities `g` and the frames' features `x`."""
    return SURE[name](g, x) if name in SURE else None


def gru_probabilities(names, videos, fold_of, folds, hidden=16, seeds=1):
    """Per-frame GRU probabilities on each video, from the fold that held it out (with `seeds` >
    1, from that fold's ensemble)."""
    out = {}
    for fold in range(folds):
        model = fit(len(names), [v for v in videos if fold_of[v[0][0]] != fold], hidden, seeds)
        for k, _, x in videos:
            if fold_of[k[0]] == fold:
                out[k] = probabilities(model, x)
    return out


def clip_probabilities(videos, clips, fold_of, folds, cfg, seeds=1):
    """Per-frame clip-transformer probabilities on each video, from the fold that held it out;
    with `seeds` > 1, the mean of that many transformers (seeds 7, 1007, 2007, ...)."""
    out = {}
    for fold in range(folds):
        tr = [(k, *target(l, x)) for k, l, x in videos if fold_of[k[0]] != fold]
        models = [tsf.train(cfg, tr, clips, seed=member_seed(i)) for i in range(seeds)]
        for k, _, _ in videos:
            if fold_of[k[0]] == fold:
                out[k] = np.mean([tsf.probabilities(m, clips[k], cfg) for m in models], axis=0)
    return out


def save_probabilities(path, videos, fold_of, gru, clip):
    """One entry per video and model, keyed "object/grasp/camera/model", plus each video's fold."""
    arrays = {}
    for k, _, _ in videos:
        name = "/".join(k)
        arrays[f"{name}/gru"] = gru[k]
        arrays[f"{name}/clip"] = clip[k]
        arrays[f"{name}/fold"] = np.asarray(fold_of[k[0]])
    np.savez_compressed(path, **arrays)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips")
    ap.add_argument("--features", required=True)
    ap.add_argument("--config", default="short-window", choices=sorted(tsf.CONFIGS))
    ap.add_argument("--folds", type=int, default=4)
    ap.add_argument("--threshold", type=float, default=0.5)
    ap.add_argument("--gru-hidden", type=int, default=16, help="the GRU's width (train_slip.py --hidden)")
    ap.add_argument("--gru-seeds", type=int, default=1, help="an ensemble of GRUs (train_slip.py --seeds)")
    ap.add_argument("--clip-seeds", type=int, default=1, help="the mean of this many clip transformers")
    ap.add_argument("--json")
    ap.add_argument("--from", dest="from_npz", nargs=2, metavar=("GRU_NPZ", "CLIP_NPZ"),
                    help="fuse the held-out probabilities of train_slip.py --probabilities and "
                         "train_timesformer.py --probabilities instead of training both models here")
    ap.add_argument("--probabilities", metavar="NPZ",
                    help="also keep both models' held-out per-frame probabilities here (for calibrate_slip.py)")
    add_truth_argument(ap)
    args = ap.parse_args()
    seed_everything(2)
    names, videos = load(args.features)
    load_truth(args.truth, args.truth_weight)
    fold_of = object_folds([k[0] for k, _, _ in videos], args.folds)
    if args.from_npz:
        # Held-out probabilities saved by train_slip.py and train_timesformer.py on the same folds
        # (run side by side, one core each), instead of training both here.
        gru_saved, clip_saved = (np.load(f) for f in args.from_npz)
        gru = {k: gru_saved["/".join(k) + "/gru"] for k, _, _ in videos}
        clip = {k: clip_saved["/".join(k) + "/" + args.config] for k, _, _ in videos}
    else:
        gru = gru_probabilities(names, videos, fold_of, args.folds, args.gru_hidden, args.gru_seeds)
        clips = tsf.load_clips(args.clips, [k for k, _, _ in videos])
        clip = clip_probabilities(videos, clips, fold_of, args.folds, tsf.CONFIGS[args.config], args.clip_seeds)
    if args.probabilities:
        save_probabilities(args.probabilities, videos, fold_of, gru, clip)
    results = []
    for name, fuse in FUSIONS.items():
        rows = []
        for k, label, x in videos:
            alarm = first_alarm(fuse(gru[k], clip[k], x), contact_gate(x[:, 0]), args.threshold,
                                sure=sureness(name, gru[k], x))
            rows.append(result_row(k, label, alarm))
        report = {domain: scored(part) for domain, part in by_domain(rows)}
        r = {"fusion": name, **report.get("real", {}), "by_domain": report}
        print(json.dumps(r), flush=True)
        results.append(r)
    if args.json:
        json.dump(results, open(args.json, "w"), indent=1)


if __name__ == "__main__":
    main()

"""Is 0.5 the right slip threshold? Reads the held-out per-frame probabilities that fuse_slip.py
keeps (--probabilities), and for each way of rating a frame (fuse_slip's FUSIONS: either model,
their mean, minimum or maximum) scores a grid of thresholds through the live gates.

A threshold picked on the same folds it is scored on flatters itself, so every pick here is
scored on a fold it was not picked on: for each fold, the threshold is chosen on the held-out
videos of the other three folds, then applied to this one; the pooled rows are scored as usual.
(The other folds' probabilities come from models that were trained with this fold's videos in
their training set, so this is a leave-one-fold-out choice of the threshold, not a fully nested
one: it needs no retraining.) Two rules are tried:

- `best balanced`: the threshold with the best balanced accuracy on the other folds;
- `false alarms <= 5 %`: the lowest threshold whose false-alarm rate on the other folds is at
  most 5 % (the issue's bound), i.e. the most recall that bound allows there.

Usage:
  python models/train/calibrate_slip.py --features target/train/features.csv \
      --probabilities target/train/fusion_probabilities.npz [--json F]
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from fuse_slip import FUSIONS  # noqa: E402
from train_slip import contact_gate, first_alarm, load, metrics, result_row, scored  # noqa: E402

THRESHOLDS = np.round(np.arange(0.20, 0.951, 0.05), 2)
LIVE = 0.5
FALSE_ALARM_BOUND = 0.05


def rows_at(videos, threshold):
    """Result rows of `videos` ((key, label, probability, gate) tuples) at one threshold."""
    return [result_row(k, label, first_alarm(p, gate, threshold)) for k, label, p, gate in videos]


def pick(table, rule):
    """The threshold `rule` picks from {threshold: metrics}."""
    if rule == "best balanced":
        # Ties go to the threshold nearest the live default.
        return max(table, key=lambda t: (round(table[t]["balanced_accuracy"], 9), -abs(t - LIVE)))
    ok = [t for t in table if table[t]["false_alarm_rate"] <= FALSE_ALARM_BOUND]
    return min(ok) if ok else max(table)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--features", required=True)
    ap.add_argument("--probabilities", required=True)
    ap.add_argument("--json")
    args = ap.parse_args()
    _, videos = load(args.features)
    saved = np.load(args.probabilities)
    fold = {k: int(saved["/".join(k) + "/fold"]) for k, _, _ in videos}
    folds = sorted(set(fold.values()))
    gates = {k: contact_gate(x[:, 0]) for k, _, x in videos}
    results = []
    for name, rate in FUSIONS.items():
        rated = [(k, label, rate(saved["/".join(k) + "/gru"], saved["/".join(k) + "/clip"]), gates[k])
                 for k, label, _ in videos]
        # Rows per fold and threshold, computed once.
        by_fold = {f: {t: rows_at([v for v in rated if fold[v[0]] == f], t) for t in THRESHOLDS} for f in folds}
        pooled = {t: metrics([r for f in folds for r in by_fold[f][t]]) for t in THRESHOLDS}
        result = {"rating": name, "live_threshold": LIVE,
                  "at_live_threshold": scored([r for f in folds for r in by_fold[f][LIVE]]),
                  "curve": [{"threshold": float(t), **{k: float(v) for k, v in pooled[t].items()}} for t in THRESHOLDS]}
        for rule in ("best balanced", "false alarms <= 5 %"):
            rows, chosen = [], []
            for f in folds:
                others = {t: metrics([r for g in folds if g != f for r in by_fold[g][t]]) for t in THRESHOLDS}
                t = pick(others, rule)
                chosen.append(float(t))
                rows += by_fold[f][t]
            result[rule] = {"thresholds_per_fold": chosen, "threshold_on_all_folds": float(pick(pooled, rule)),
                            **scored(rows)}
        print(json.dumps({k: v for k, v in result.items() if k != "curve"}), flush=True)
        results.append(result)
    if args.json:
        json.dump(results, open(args.json, "w"), indent=1)


if __name__ == "__main__":
    main()

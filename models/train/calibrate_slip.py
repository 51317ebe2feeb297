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
  most 5 % (the false-alarm target of the model card), i.e. the most recall that bound allows there.

The same two rules then pick the debounce too: how many frames in a row at or over the threshold
turn the slip gate on (the live gate: 2), from 2 to 12, jointly with the threshold. A longer
debounce rejects short bursts of high probability, at the cost of alarm latency (40 ms a frame).

Usage:
  python models/train/calibrate_slip.py --features target/train/features.csv \
      --probabilities target/train/fusion_probabilities.npz [--json F] [--per-object] [--lead]
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from fuse_slip import FUSIONS, sureness  # noqa: E402
from train_slip import contact_gate, first_alarm, load, metrics, result_row, scored  # noqa: E402

THRESHOLDS = np.round(np.arange(0.20, 0.951, 0.05), 2)
ON_FRAMES = (2, 3, 4, 6, 8, 12)
LIVE = (0.5, 2)  # threshold, frames to turn the gate on
FALSE_ALARM_BOUND = 0.05
STUDIES = {
    "threshold": [(t, LIVE[1]) for t in THRESHOLDS],
    "threshold and debounce": [(t, on) for t in THRESHOLDS for on in ON_FRAMES],
}


def rows_at(videos, setting):
    """Result rows of `videos` ((key, label, probability, gate, sureness) tuples) at one
    (threshold, on-frames) setting."""
    threshold, on = setting
    return [result_row(k, label, first_alarm(p, gate, threshold, on, sure)) for k, label, p, gate, sure in videos]


def mean_alarm(saved, k, gate, x):
    """The first alarm of the mean of the two (the `fused` detector) on video `k` at the live
    setting; `x`: the video's features per frame."""
    g, t = (saved["/".join(k) + "/" + m] for m in ("gru", "clip"))
    name = "mean of the two"
    return first_alarm(FUSIONS[name](g, t, x), gate, *LIVE, sure=sureness(name, g, x))


def pick(table, rule):
    """The setting `rule` picks from {(threshold, on_frames): metrics}. Ties go to the setting
    nearest the live one."""
    def near(s):
        return -abs(s[0] - LIVE[0]), -abs(s[1] - LIVE[1])
    if rule == "best balanced":
        return max(table, key=lambda s: (round(table[s]["balanced_accuracy"], 9), *near(s)))
    ok = [s for s in table if table[s]["false_alarm_rate"] <= FALSE_ALARM_BOUND]
    if ok:  # the most recall the bound allows; among equals the lowest threshold, fewest frames
        return max(ok, key=lambda s: (round(table[s]["slip_recall"], 9), -s[0], -s[1]))
    return min(table, key=lambda s: (round(table[s]["false_alarm_rate"], 9), -s[0], s[1]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--features", required=True)
    ap.add_argument("--probabilities", required=True)
    ap.add_argument("--json")
    ap.add_argument("--per-object", action="store_true",
                    help="also list, per object, the missed slips and false alarms of the mean at the live setting")
    ap.add_argument("--lead", action="store_true",
                    help="also say how long before the object left the gel the mean alarmed, where it did leave")
    args = ap.parse_args()
    _, videos = load(args.features)
    saved = np.load(args.probabilities)
    fold = {k: int(saved["/".join(k) + "/fold"]) for k, _, _ in videos}
    folds = sorted(set(fold.values()))
    gates = {k: contact_gate(x[:, 0]) for k, _, x in videos}
    features = {k: x for k, _, x in videos}
    results = []
    settings = sorted(set(s for grid in STUDIES.values() for s in grid))
    for name, rate in FUSIONS.items():
        pairs = {k: (saved["/".join(k) + "/gru"], saved["/".join(k) + "/clip"]) for k, _, _ in videos}
        rated = [(k, label, rate(*pairs[k], features[k]), gates[k], sureness(name, pairs[k][0], features[k])) for k, label, _ in videos]
        # Rows per fold and setting, computed once.
        by_fold = {f: {s: rows_at([v for v in rated if fold[v[0]] == f], s) for s in settings} for f in folds}
        pooled = {s: metrics([r for f in folds for r in by_fold[f][s]]) for s in settings}
        result = {"rating": name, "live_threshold": LIVE[0], "live_on_frames": LIVE[1],
                  "at_live_setting": scored([r for f in folds for r in by_fold[f][LIVE]]),
                  "curve": [{"threshold": float(t), "on_frames": on, **{k: float(v) for k, v in pooled[(t, on)].items()}}
                            for t, on in settings]}
        for study, grid in STUDIES.items():
            for rule in ("best balanced", "false alarms <= 5 %"):
                rows, chosen = [], []
                for f in folds:
                    others = {s: metrics([r for g in folds if g != f for r in by_fold[g][s]]) for s in grid}
                    s = pick(others, rule)
                    chosen.append([float(s[0]), s[1]])
                    rows += by_fold[f][s]
                on_all = pick({s: pooled[s] for s in grid}, rule)
                result[f"{study}: {rule}"] = {"per_fold": chosen, "on_all_folds": [float(on_all[0]), on_all[1]],
                                              **scored(rows)}
        print(json.dumps({k: v for k, v in result.items() if k != "curve"}), flush=True)
        results.append(result)
    if args.json:
        json.dump(results, open(args.json, "w"), indent=1)
    if args.per_object:
        print_per_object(videos, saved, gates)
    if args.lead:
        print_lead(videos, saved, gates)


def print_per_object(videos, saved, gates):
    """Where the mean's errors are, at the live setting: per object, missed slip videos and
    stable videos that alarmed, the worst first."""
    errors = {}
    for k, label, x in videos:
        alarmed = mean_alarm(saved, k, gates[k], x) is not None
        e = errors.setdefault(k[0], {"slip": 0, "missed": 0, "stable": 0, "false_alarms": 0})
        e[label] += 1
        e["missed" if label == "slip" else "false_alarms"] += (label == "slip") != alarmed
    for obj, e in sorted(errors.items(), key=lambda oe: -(oe[1]["missed"] + oe[1]["false_alarms"])):
        print(f"{obj:26s} missed {e['missed']}/{e['slip']}  false alarms {e['false_alarms']}/{e['stable']}")


def print_lead(videos, saved, gates, fps=25.0, gone_frames=5):
    """The slip onset is not marked, but where a slip video's object leaves the gel (the contact
    gate is off for its last `gone_frames` frames or more) that moment bounds it from above: how
    long before it did the mean alarm, at the live setting?"""
    leads, missed, late = [], 0, 0
    for k, label, x in videos:
        gate = gates[k]
        if label != "slip" or not gate.any():
            continue
        last = int(np.nonzero(gate)[0][-1])
        if len(gate) - 1 - last < gone_frames:
            continue
        alarm = mean_alarm(saved, k, gate, x)
        if alarm is None:
            missed += 1
        elif alarm > last:
            late += 1
        else:
            leads.append((last - alarm) / fps)
    n = len(leads) + missed + late
    q = np.percentile(leads, [25, 50, 75]) if leads else [float("nan")] * 3
    print(f"slip videos whose object leaves the gel: {n}; alarmed before it left: {len(leads)}, after: {late}, "
          f"never: {missed}; lead time median {q[1]:.2f} s (quartiles {q[0]:.2f}-{q[2]:.2f} s)")


if __name__ == "__main__":
    main()

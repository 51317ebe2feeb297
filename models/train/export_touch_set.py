"""Writes the touch labels of train_touch.py as a folder `sixthfinger eval touch` reads: PNG
frames, their untouched reference and touch.csv (`image,label,reference`). Every "none" frame
and an even sample of the "contact" frames of each qualifying video, so that the Rust detectors
(baseline and model, preprocessing included) can be scored on the same real frames.

Usage:
  python models/train/export_touch_set.py --dataset ../shared/data/gelsight-mini-slip \
      --clips target/train/clips --out target/train/touch_set [--contact-per-video 6]
"""

import argparse
import csv
import json
import os
import subprocess
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from prepare_clips import HEIGHT, WIDTH, decode  # noqa: E402
from train_touch import NONE_FRAMES, PRESSED, STEADY, change  # noqa: E402


def write_png(path, rgb):
    subprocess.run(["ffmpeg", "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s",
                    f"{WIDTH}x{HEIGHT}", "-i", "-", path], input=rgb.tobytes(), check=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--clips", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--contact-per-video", type=int, default=6)
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    rows = []
    grasps = {(r["object"], r["grasp"]): r for r in csv.DictReader(open(os.path.join(args.dataset, "grasps.csv")))}
    for v in json.load(open(os.path.join(args.clips, "index.json"))):
        a = np.load(os.path.join(args.clips, v["file"])).astype(np.float32) / 25.0
        if len(a) < 8:
            continue
        s = change(a, a[1])
        if s[2:6].max() > STEADY or s.max() < PRESSED:
            continue
        none = [t for t in range(1, NONE_FRAMES + 1) if s[t] <= STEADY]
        pressed = np.nonzero(s >= PRESSED)[0]
        pick = pressed[np.linspace(0, len(pressed) - 1, min(args.contact_per_video, len(pressed))).astype(int)]
        frames = decode(os.path.join(args.dataset, grasps[(v["object"], v["grasp"])][v["camera"]]))
        stem = v["file"][:-4]
        write_png(os.path.join(args.out, f"{stem}__ref.png"), frames[1])
        for t, label in [(t, "none") for t in none] + [(int(t), "contact") for t in pick]:
            name = f"{stem}__{t:04d}.png"
            write_png(os.path.join(args.out, name), frames[t])
            rows.append((name, label, f"{stem}__ref.png"))
    with open(os.path.join(args.out, "touch.csv"), "w") as f:
        f.write("image,label,reference\n")
        for r in rows:
            f.write(",".join(r) + "\n")
    print(f"{len(rows)} images in {args.out}")


if __name__ == "__main__":
    main()

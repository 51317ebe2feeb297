"""Decodes every video of a dataset laid out like ../shared/data/gelsight-mini-slip into the model
input resolution the server uses (server/perception/preprocess.rs): the 320x240 RGB frame averaged
over 5x5 pixel blocks, per channel, giving 48x64x3. Stored exactly, as block sums (uint16), one
.npy per video plus an index.json, so that training reads 300 videos in seconds.

Usage:
  python models/train/prepare_clips.py --dataset ../shared/data/gelsight-mini-slip [--dataset DIR ...] --out target/train/clips

Several datasets (the real recordings and the simulator's, `eval closed-loop --record`) go into one
index; their object names must differ. Every column of grasps.csv besides object, grasp and label is
a camera; an empty cell is a camera that did not record that grasp.
"""

import argparse
import csv
import json
import os
import subprocess

import numpy as np

WIDTH, HEIGHT, BLOCK = 320, 240, 5


def decode(path):
    raw = subprocess.run(
        ["ffmpeg", "-v", "error", "-threads", "1", "-i", path, "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
        check=True, capture_output=True).stdout
    n = len(raw) // (WIDTH * HEIGHT * 3)
    return np.frombuffer(raw[:n * WIDTH * HEIGHT * 3], np.uint8).reshape(n, HEIGHT, WIDTH, 3)


def block_sums(frames):
    """[n, 240, 320, 3] u8 -> [n, 3, 48, 64] u16 sums over 5x5 blocks (exact)."""
    n = frames.shape[0]
    x = frames.reshape(n, HEIGHT // BLOCK, BLOCK, WIDTH // BLOCK, BLOCK, 3).astype(np.uint16)
    return x.sum(axis=(2, 4), dtype=np.uint16).transpose(0, 3, 1, 2).copy()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True, action="append")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    index = []
    for dataset in args.dataset:
        with open(os.path.join(dataset, "grasps.csv")) as f:
            for row in csv.DictReader(f):
                for camera in [c for c in row if c not in ("object", "grasp", "label")]:
                    if not row[camera]:
                        continue
                    name = f"{row['object']}__{row['grasp']}__{camera}.npy"
                    out = os.path.join(args.out, name)
                    if not os.path.exists(out):
                        np.save(out, block_sums(decode(os.path.join(dataset, row[camera]))))
                    index.append({"object": row["object"], "grasp": row["grasp"], "camera": camera,
                                  "label": row["label"], "file": name})
    with open(os.path.join(args.out, "index.json"), "w") as f:
        json.dump(index, f, indent=1)
    print(f"{len(index)} videos in {args.out}")


if __name__ == "__main__":
    main()

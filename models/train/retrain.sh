#!/usr/bin/env bash
# Retrains every shipped model from a folder of recordings laid out like
# ../shared/data/gelsight-mini-slip (grasps.csv + AVI files), evaluates each with 4-fold
# object-held-out cross-validation and writes the ONNX files the server loads into models/.
#
#   models/train/retrain.sh [DATASET]          (default ../shared/data/gelsight-mini-slip)
#
# Needs python3 (venv) and ffmpeg. Seeded: a rerun on the same data gives the same numbers.
# The cross-validation results go to target/train/*.json; the model card quotes them.
# CPU only; the transformer ablation takes most of the time (drop --ablation below to skip it;
# TRAIN_THREADS=2 gives the transformer both cores). models/README.md says how long a run takes.
set -euo pipefail
cd "$(dirname "$0")/../.."
dataset=${1:-../shared/data/gelsight-mini-slip}
out=target/train
mkdir -p "$out"
if [ ! -x target/train-venv/bin/python ]; then
    python3 -m venv target/train-venv
    target/train-venv/bin/pip install -q -r models/train/requirements.txt
fi
py=target/train-venv/bin/python
cargo run --release -- eval features --dataset "$dataset" --out "$out/features.csv"
"$py" models/train/prepare_clips.py --dataset "$dataset" --out "$out/clips"
"$py" models/train/train_touch.py --clips "$out/clips" --export models/touch.onnx --json "$out/touch_cv.json"
"$py" models/train/train_slip.py --features "$out/features.csv" --seeds 3 --export models/slip.onnx --json "$out/cv.json"
"$py" models/train/train_timesformer.py --clips "$out/clips" --features "$out/features.csv" \
    --config short-window --export models/slip_timesformer.onnx --json "$out/timesformer_cv.json" --ablation
echo "models written to models/; cross-validation in $out/*.json"

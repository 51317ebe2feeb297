#!/usr/bin/env bash
# Retrains every shipped model from a folder of recordings laid out like
# ../shared/data/gelsight-mini-slip (grasps.csv + AVI files), evaluates each with 4-fold
# object-held-out cross-validation and writes the ONNX files the server loads into models/.
#
#   models/train/retrain.sh [DATASET]          (default ../shared/data/gelsight-mini-slip)
#   RETRAIN_SIM=0 models/train/retrain.sh ...  (the real recordings alone, see below)
#   RETRAIN_CAMERA=1 models/train/retrain.sh ... (the simulated grasps through the camera's path)
#
# Needs python3 (venv) and ffmpeg. Seeded: a rerun on the same data gives the same numbers.
# The cross-validation results go to target/train/*.json; the model card quotes them.
# CPU only; the transformer ablation takes most of the time (drop --ablation below to skip it;
# TRAIN_THREADS=2 gives the transformer both cores). models/README.md says how long a run takes.
#
# Beside the recordings, the shipped models learn grasps recorded on the simulator: two
# closed-loop runs over the nine objects the force policy was tuned on (the five others stay
# unseen by the models too), recorded losslessly with their ground truth (`eval closed-loop
# --record`): seed 101 at the default 300 mA start, where most grasps slip as they are lifted, and
# seed 102 at 700 mA, where most hold still; the evaluation itself runs seed 1. Their videos learn
# from the per-frame truth (`--truth`), and every figure is reported for the real recordings and
# the simulated grasps apart. They are recorded once into target/train/sim-*; delete those folders
# to record anew. RETRAIN_SIM=0 leaves them out (models/EXPERIMENTS.md has what that gave).
# RETRAIN_CAMERA=1 records them the real sensor's way instead (`--real-path`: scaled up to the
# camera's size, encoded as its MJPEG, decoded as the service decodes a GelSight Mini's frame,
# recorded as decoded), into target/train/sim-camera-*; about 3 CPU-hours, run side by side.
# The shipped models were not trained so: EXPERIMENTS.md has what it gave.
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
cargo build --release
datasets=(real:"$dataset")
truth=()
if [ "${RETRAIN_SIM:-1}" = 1 ]; then
    tuned=(--object "paper cup" --object "plastic bottle" --object "ceramic mug" --object "drink can"
           --object tomato --object "bread roll" --object apple --object "tennis ball" --object "remote control")
    sim=sim path=()
    [ "${RETRAIN_CAMERA:-0}" = 1 ] && sim=sim-camera path=(--real-path)
    record() {  # SEED POURS SETTINGS
        [ -f "$out/$sim-$1/grasps.csv" ] && return
        rm -rf "$out/$sim-$1"
        target/release/sixthfinger eval closed-loop --deterministic --seed "$1" --grasps-per-object 12 \
            --pours "$2" --threads 2 --settings "$3" "${tuned[@]}" "${path[@]}" --record "$out/$sim-$1"
    }
    # Side by side: one run's last objects do not keep both cores busy.
    record 101 20 '{}' & first=$!
    record 102 10 '{"initial_current_ma": 700}' & second=$!
    wait "$first"; wait "$second"
    datasets+=($sim-101:"$out/$sim-101" $sim-102:"$out/$sim-102")
    truth=(--truth "$out/$sim-101" --truth "$out/$sim-102")
fi
clip_sets=()
for d in "${datasets[@]}"; do
    target/release/sixthfinger eval features --dataset "${d#*:}" --out "$out/features-${d%%:*}.csv"
    clip_sets+=(--dataset "${d#*:}")
done
{ head -1 "$out/features-real.csv"; for d in "${datasets[@]}"; do tail -n +2 "$out/features-${d%%:*}.csv"; done; } \
    > "$out/features.csv"
"$py" models/train/prepare_clips.py "${clip_sets[@]}" --out "$out/clips"
"$py" models/train/train_touch.py --clips "$out/clips" --export models/touch.onnx --json "$out/touch_cv.json"
"$py" models/train/train_slip.py --features "$out/features.csv" --seeds 3 "${truth[@]}" \
    --export models/slip.onnx --json "$out/cv.json"
"$py" models/train/train_timesformer.py --clips "$out/clips" --features "$out/features.csv" "${truth[@]}" \
    --config short-window --export models/slip_timesformer.onnx --json "$out/timesformer_cv.json" --ablation
echo "models written to models/; cross-validation in $out/*.json"

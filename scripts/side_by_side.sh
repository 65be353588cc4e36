#!/bin/bash
# docs/performance.md's side-by-side table: ours (`swindepth bench`, `swindepth predict`)
# and the official PyTorch code / ONNX Runtime (scripts/side_by_side.py), interleaved row by
# row for ROUNDS rounds, so that both see the same minutes of this VM (its speed drifts).
#
#   scripts/side_by_side.sh [ROUNDS] 2>&1 | tee side_by_side.log
#
# Needs a release build (cargo build --release), data/synth (the demo's world: swindepth demo
# renders it, or swindepth synth --out data/synth) and PYTHON (default ~/ref-venv/bin/python)
# with torch, onnxruntime, onnxscript (../shared/reference/README.md, plus
# `pip install onnxruntime onnxscript onnx`). Threads: 2 on both sides. Each round's ONNX rows:
# ONNX Runtime on the official model's dynamo export, then on `swindepth export`'s.
set -euo pipefail
ROUNDS=${1:-2}
BIN=${SWINDEPTH_BIN:-target/release/swindepth}
PY=${PYTHON:-$HOME/ref-venv/bin/python}
S=scripts/side_by_side.py
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
export RAYON_NUM_THREADS=2

# A 30-frame 640x192 H.264 clip and paper-size weights (one step, only for their shapes).
$BIN synth --out "$WORK/clip" --sequences --drives 2 --frames 30 --width 640 --height 192 --no-lidar > /dev/null
CLIP=$(ls "$WORK"/clip/videos/test/*.mp4 | head -1)
$BIN train --data-path data/synth --split-file data/synth/splits/train_files.txt --out "$WORK/paper" --preset paper --png \
  --batch-size 1 --steps 1 --num-workers 1 > /dev/null
WEIGHTS=$(ls "$WORK"/paper/weights.safetensors 2>/dev/null || ls "$WORK"/paper/*/weights.safetensors | tail -1)
# Our export of those weights (swindepth export), timed by scripts/onnx_bench.py as
# side_by_side.py times the official model's export.
$BIN export --weights "$WEIGHTS" --out "$WORK/ours.onnx" > /dev/null

for r in $(seq "$ROUNDS"); do
  echo "## round $r ($(date -u +%H:%M))"
  $BIN bench --batch 0 --iterations 5
  $PY $S forward --config paper --height 192 --width 640 --batch 1
  $PY $S onnx --config paper --height 192 --width 640 --batch 1 --onnx-cache "$WORK/depth.onnx"
  $PY scripts/onnx_bench.py "$WORK/ours.onnx" --batch 1
  $BIN bench --model demo --height 64 --width 224 --forward-batch 1 --batch 6
  $PY $S step --config demo --height 64 --width 224 --batch 6 --world data/synth
  $BIN bench --batch 2 --warmup 1 --iterations 3
  $PY $S step --config paper --height 192 --width 640 --batch 2 --world data/synth --warmup 1 --iterations 3
  rm -rf "$WORK/pred"
  t0=$(date +%s.%N)
  $BIN predict --weights "$WEIGHTS" --input "$CLIP" --out "$WORK/pred" > /dev/null
  t1=$(date +%s.%N)
  n=$(ls "$WORK"/pred/*_disp.png | wc -l)
  python3 -c "print('video predict 640x192: $n frames in %.1f s, %.2f frames/s (whole command)' % ($t1 - $t0, $n / ($t1 - $t0)))"
done

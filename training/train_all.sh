#!/usr/bin/env bash
# Reproduce every shipped model: train on the data in ../shared/data, export to ../models, check parity.
# Each run resumes from its last checkpoint when restarted (--resume), so the script can be run again after an
# interruption. Usage: ./train_all.sh [dut|eth-ucy|sequential|select|all]   (run from training/, with ../.venv)
# On a shared 2-core machine, OMP_NUM_THREADS=1 and two of these in parallel (dut, eth-ucy) use it best.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PY:-../.venv/bin/python}
what=${1:-all}

train_export() {  # data name out-onnx epochs
  local data=$1 name=$2 out=$3 epochs=$4 run="runs/${1}/${2}"
  if [ -f "$out" ] && [ "$out" -nt "$run/best.pt" ] && [ -z "${FORCE:-}" ]; then echo "up to date: $out"; return; fi
  $PY -m pedcast_train.train --model "$name" --data "$data" --epochs "$epochs" --batch-peds 256 --lr 3e-3 \
      --seed 0 --out "$run" --resume
  $PY -m pedcast_train.export --checkpoint "$run/best.pt" --out "$out"
}

if [ "$what" = dut ] || [ "$what" = all ]; then
  $PY -m pedcast_train.export --model linear --out ../models/linear.onnx --trained-on none
  for m in si-pvi-conv social-stgcnn conv pvi-conv social-iwstcnn; do
    train_export dut "$m" "../models/$m.onnx" 30
  done
fi
if [ "$what" = eth-ucy ] || [ "$what" = all ]; then
  for m in social-stgcnn si-pvi-conv; do
    for split in eth hotel univ zara1 zara2; do
      train_export "eth-ucy/$split" "$m" "../models/benchmarks/eth-ucy/$split/$m.onnx" 25
    done
  done
fi
# The sequential family and the velocity ablations (issue "The sequential family and the ablations").
train_export_lr() {  # data name out-onnx epochs lr
  local data=$1 name=$2 out=$3 epochs=$4 lr=$5 run="runs/${1}/${2}"
  if [ -f "$out" ] && [ "$out" -nt "$run/best.pt" ] && [ -z "${FORCE:-}" ]; then echo "up to date: $out"; return; fi
  $PY -m pedcast_train.train --model "$name" --data "$data" --epochs "$epochs" --batch-peds 256 --lr "$lr" \
      --seed 0 --out "$run" --resume
  $PY -m pedcast_train.export --checkpoint "$run/best.pt" --out "$out"
}
if [ "$what" = sequential ] || [ "$what" = all ]; then
  for m in si-pvi-lstm lstm si-lstm; do train_export_lr dut "$m" "../models/$m.onnx" 20 3e-3; done
  train_export_lr dut social-gan ../models/social-gan.onnx 15 1e-3
  train_export_lr dut social-lstm ../models/social-lstm.onnx 12 3e-3
  for m in si-pvi-conv-vel pvi-conv-vel; do train_export_lr dut "$m" "../models/$m.onnx" 30 3e-3; done
  for m in si-pvi-lstm-vel si-lstm-vel; do train_export_lr dut "$m" "../models/$m.onnx" 20 3e-3; done
fi
# Issue 11: trained on DUT fit, the epoch chosen on DUT select (DUT val untouched); 20 epochs; the seed shipped is
# the one best on DUT select (MODELS.md, "Seeds").
train_export_select() {  # name out-onnx epochs lr seed run-dir
  local name=$1 out=$2 epochs=$3 lr=$4 seed=$5 run=$6
  if [ -f "$out" ] && [ "$out" -nt "$run/best.pt" ] && [ -z "${FORCE:-}" ]; then echo "up to date: $out"; return; fi
  $PY -m pedcast_train.train --model "$name" --data dut --select-on select --epochs "$epochs" --batch-peds 256 \
      --lr "$lr" --seed "$seed" --out "$run" --resume
  $PY -m pedcast_train.export --checkpoint "$run/best.pt" --out "$out"
}
if [ "$what" = select ] || [ "$what" = all ]; then
  train_export_select si-conv-vel ../models/si-conv-vel.onnx 20 3e-3 0 runs/dut-select/si-conv-vel
  train_export_select si-pvi-conv-vel-latent ../models/si-pvi-conv-vel-latent.onnx 20 3e-3 2 \
      runs/dut-select/si-pvi-conv-vel-latent-seed2
fi

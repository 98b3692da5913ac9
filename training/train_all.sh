#!/usr/bin/env bash
# Reproduce every shipped model: train on the data in ../shared/data, export to ../models, check parity.
# Usage: ./train_all.sh [dut|ship|eth-ucy|all]   (run from training/, with ../.venv)
#   dut      train every DUT model on DUT fit, the epoch chosen on DUT select (seed_runs.sh: the claim pairs with
#            seeds 0, 1, 2, the other models with seed 0; recorded runs are skipped), then `ship`
#   ship     export each DUT model's seed best on DUT select from its record in seed-records/ (no training)
#   eth-ucy  the ETH/UCY leave-one-out benchmark files under ../models/benchmarks/
# Runs resume from their last checkpoint when restarted (--resume). On a shared 2-core machine, OMP_NUM_THREADS=1
# and two of these in parallel (dut, eth-ucy) use it best.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PY:-../.venv/bin/python}
what=${1:-all}
# Every DUT model but `linear`; the first nine are the claim pairs of issue 11 (three seeds each).
CLAIMS=(si-lstm si-pvi-lstm si-lstm-vel si-pvi-lstm-vel social-stgcnn si-pvi-conv si-conv-vel si-pvi-conv-vel
        si-pvi-conv-vel-latent)
OTHERS=(conv pvi-conv pvi-conv-vel social-iwstcnn lstm social-gan social-lstm)
# The joint model of issue 30 (three seeds; its pilot twin si-pvi-conv-vel-world, seed 0, ships no file).
JOINT=(si-pvi-conv-vel-joint)
# The neighbourhood variants of issue 31 (three seeds each): each pedestrian's 8 nearest pedestrians and vehicles.
NEIGHBOURHOOD=(si-pvi-conv-vel-latent-k8 si-pvi-lstm-vel-k8)
# The plan-aware model of issue 43 (contract v1.3, three seeds; the default's schedule), shipped like the others.
PLANS=(si-pvi-conv-vel-latent-plan)

ship() {  # model [dir]: export the recorded seed that is best on DUT select (pedcast_train.seeds --best) to dir
  local m=$1 dir=${2:-../models} records seed
  records=(seed-records/"$m"-seed[0-9].json)
  [ -f "${records[0]}" ] || { echo "no seed records of $m: ./train_all.sh dut trains them" >&2; exit 1; }
  seed=$($PY -m pedcast_train.seeds --best "${records[@]}")
  echo "$m: seed $seed of ${#records[@]}"
  $PY -m pedcast_train.export --checkpoint "seed-records/$m-seed$seed.pt" --out "$dir/$m.onnx"
}

if [ "$what" = dut ] || [ "$what" = all ]; then
  ./seed_runs.sh "${CLAIMS[@]}"
  SEEDS=0 ./seed_runs.sh "${OTHERS[@]}"
  ./seed_runs.sh "${JOINT[@]}"
  ./seed_runs.sh "${NEIGHBOURHOOD[@]}"
  ./seed_runs.sh "${PLANS[@]}"
  SEEDS=0 ./seed_runs.sh si-pvi-conv-vel-world
  # The experiments of models/MODELS.md that ship no file: PVI under the latent sampler, ETH/UCY added to DUT fit.
  ./seed_runs.sh si-conv-vel-latent
  DATA=dut+eth-ucy ./seed_runs.sh si-pvi-conv-vel-latent
fi
if [ "$what" = dut ] || [ "$what" = ship ] || [ "$what" = all ]; then
  $PY -m pedcast_train.export --model linear --out ../models/linear.onnx --trained-on none
  for m in "${CLAIMS[@]}" "${OTHERS[@]}" "${JOINT[@]}" "${NEIGHBOURHOOD[@]}" "${PLANS[@]}"; do ship "$m"; done
fi
train_export() {  # data name out-onnx epochs
  local data=$1 name=$2 out=$3 epochs=$4 run="runs/${1}/${2}"
  if [ -f "$out" ] && [ "$out" -nt "$run/best.pt" ] && [ -z "${FORCE:-}" ]; then echo "up to date: $out"; return; fi
  $PY -m pedcast_train.train --model "$name" --data "$data" --epochs "$epochs" --batch-peds 256 --lr 3e-3 \
      --seed 0 --out "$run" --resume
  $PY -m pedcast_train.export --checkpoint "$run/best.pt" --out "$out"
}
if [ "$what" = eth-ucy ] || [ "$what" = all ]; then
  for m in social-stgcnn si-pvi-conv; do
    for split in eth hotel univ zara1 zara2; do
      train_export "eth-ucy/$split" "$m" "../models/benchmarks/eth-ucy/$split/$m.onnx" 25
    done
  done
fi

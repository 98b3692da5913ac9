#!/usr/bin/env bash
# Issue 30, part 4: the budgeted selection protocol (models/MODELS.md, "Choosing by folds"). One model family,
# seed 0, trained 20 epochs on DUT's training clips minus fold K (data.DUT_FOLDS), with and without every ETH/UCY
# scene added, each epoch measured on fold K; the last epoch's numbers decide (no epoch is chosen on the fold).
# Each run's run.json (its history holds every epoch's fold ADE/FDE) goes to seed-records/folds/NAME.run.json,
# NAME = MODEL[+DATA]-foldK, committed; a recorded run is skipped, so the script resumes where a session ended.
# Usage: [FOLDS="0 1"] [DATAS="dut dut+eth-ucy"] ./fold_runs.sh [MODEL]   (two invocations with different FOLDS use
# both cores). Then `python -m pedcast_train.folds seed-records/folds` prints the table of models/MODELS.md.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PY:-../.venv/bin/python}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
model=${1:-si-pvi-conv-vel-latent}
mkdir -p runs/folds seed-records/folds
for fold in ${FOLDS:-0 1 2 3}; do
  for data in ${DATAS:-dut dut+eth-ucy}; do
    name=$model
    [ "$data" = dut ] || name="$model+$data"
    name="$name-fold$fold"
    record="seed-records/folds/$name.run.json"
    if [ -f "$record" ]; then echo "recorded: $record"; continue; fi
    out="runs/folds/$name"
    nice -n 19 $PY -m pedcast_train.train --model "$model" --data "$data" --fold "$fold" --epochs 20 --lr 3e-3 \
        --batch-peds 256 --seed 0 --out "$out" --resume > "$out.log" 2>&1 || { echo "failed: $out (see $out.log)"; exit 1; }
    cp "$out/run.json" "$record"
    echo "$(date -u +%H:%M:%S) finished $out -> $record"
  done
done

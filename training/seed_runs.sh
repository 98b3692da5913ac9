#!/usr/bin/env bash
# Issue 11 part 3: the pairs that the paper's claims rest on, 3 seeds each, all under the same protocol (trained on
# DUT fit, 20 epochs, epoch chosen on DUT select). One model's three seeds run before the next model's, so that a
# session that ends early leaves whole models. After each run its record (summary + metrics on DUT select and val)
# goes to seed-records/MODEL-seedS.json, its best.pt and run.json to seed-records/MODEL-seedS.{pt,run.json}, all
# committed (export.py reads the run.json beside a checkpoint): `runs/` is not kept between sessions, and a model
# whose three records exist is skipped. Resumable (--resume) and deterministic for a seed (same seed = same weights).
# Usage: ./seed_runs.sh [MODEL ...]   (default: every model below; two invocations with different models use both
# cores). Then the tables: python -m pedcast_train.seeds seed-records/A-seed{0,1,2}.json --runs seed-records/B-seed…
set -euo pipefail
cd "$(dirname "$0")"
PY=${PY:-../.venv/bin/python}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
PAIRS=(si-lstm si-pvi-lstm  si-lstm-vel si-pvi-lstm-vel  social-stgcnn si-pvi-conv  si-conv-vel si-pvi-conv-vel
       si-pvi-conv-vel-latent)
models=("${@:-${PAIRS[@]}}")
mkdir -p runs/dut-select seed-records
for m in "${models[@]}"; do
  for seed in 0 1 2; do
    record="seed-records/$m-seed$seed.json"
    if [ -f "$record" ]; then echo "recorded: $record"; continue; fi
    out="runs/dut-select/$m-seed$seed"
    if ! { [ -f "$out/run.json" ] && grep -q '"epoch": 19' "$out/run.json"; }; then
      nice -n 19 $PY -m pedcast_train.train --model "$m" --data dut --select-on select --epochs 20 --batch-peds 256 \
          --lr 3e-3 --seed "$seed" --out "$out" --resume > "$out.log" 2>&1 || { echo "failed: $out (see $out.log)"; exit 1; }
    fi
    nice -n 19 $PY -m pedcast_train.seeds "$out" --record seed-records > /dev/null
    # The checkpoint too (16-128 KB): a later session exports the seed it ships without training it again.
    cp "$out/best.pt" "seed-records/$m-seed$seed.pt"
    cp "$out/run.json" "seed-records/$m-seed$seed.run.json"
    echo "$(date -u +%H:%M:%S) finished $out -> $record"
  done
done

#!/usr/bin/env bash
# Issue 11 part 3: the pairs that the paper's claims rest on, 3 seeds each, all under the same protocol (trained on
# DUT fit, 20 epochs, epoch chosen on DUT select). Resumable (--resume) and deterministic for a seed, so a session
# can run a few and the next one continue; `training/runs/` is not kept between sessions, so rerun what a later
# summary needs (same seed = same weights). Usage: ./seed_runs.sh [MODEL ...]   (default: every model below)
# Then: python -m pedcast_train.seeds runs/dut-select/A-seed0 runs/dut-select/A-seed1 runs/dut-select/A-seed2 \
#         --runs runs/dut-select/B-seed0 runs/dut-select/B-seed1 runs/dut-select/B-seed2
# prints mean ± sd on DUT select and DUT val for the pair A / B; MODELS.md states an effect only where it exceeds
# the spread, and ships per model the seed that is best on DUT select.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PY:-../.venv/bin/python}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
PAIRS=(si-lstm si-pvi-lstm  si-lstm-vel si-pvi-lstm-vel  social-stgcnn si-pvi-conv  si-conv-vel si-pvi-conv-vel
       si-pvi-conv-vel-latent)
models=("${@:-${PAIRS[@]}}")
mkdir -p runs/dut-select
for seed in 0 1 2; do
  for m in "${models[@]}"; do
    out="runs/dut-select/$m-seed$seed"
    if [ -f "$out/run.json" ] && grep -q '"epoch": 19' "$out/run.json"; then echo "done: $out"; continue; fi
    nice -n 19 $PY -m pedcast_train.train --model "$m" --data dut --select-on select --epochs 20 --batch-peds 256 \
        --lr 3e-3 --seed "$seed" --out "$out" --resume > "$out.log" 2>&1 || { echo "failed: $out (see $out.log)"; exit 1; }
    echo "$(date -u +%H:%M:%S) finished $out"
  done
done

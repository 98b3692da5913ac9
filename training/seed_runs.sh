#!/usr/bin/env bash
# Issue 11: every shipped DUT model trained on DUT fit, its epoch chosen on DUT select (DUT val untouched); the
# pairs that the paper's claims rest on with 3 seeds each, the other models with seed 0 (SEEDS=0). One model's seeds
# run before the next model's, so that a session that ends early leaves whole models. After each run its record
# (summary + metrics on DUT select and val) goes to seed-records/RUN.json, its best.pt and run.json to
# seed-records/RUN.{pt,run.json} (RUN = MODEL-seedS, or MODEL+DATA-seedS for other training data), all committed
# (export.py reads the run.json beside a checkpoint): `runs/` is not kept between sessions, and a recorded run is
# skipped. Resumable (--resume) and deterministic for a seed (same seed = same weights).
# TWIN=MODEL (a plan-aware model's plan-blind twin, issue 43): each seed starts from the twin's recorded checkpoint
# of that seed (train.py --init-twin) and is fine-tuned 10 epochs at 1e-3, recorded as MODEL-twin-seedS.
# Usage: [SEEDS="1 2"] [DATA=dut+eth-ucy] [TWIN=MODEL] ./seed_runs.sh [MODEL ...]   (default: the claim pairs below; two
# invocations with different models or seeds use both cores). Then `./train_all.sh ship` exports the seed best on
# DUT select per model, and `python -m pedcast_train.seeds seed-records/A-seed{0,1,2}.json --runs … --pairs` prints
# the tables of models/MODELS.md.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PY:-../.venv/bin/python}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
DATA=${DATA:-dut}
PAIRS=(si-lstm si-pvi-lstm  si-lstm-vel si-pvi-lstm-vel  social-stgcnn si-pvi-conv  si-conv-vel si-pvi-conv-vel
       si-pvi-conv-vel-latent)
models=("${@:-${PAIRS[@]}}")
mkdir -p runs/dut-select seed-records
for m in "${models[@]}"; do
  case "$m" in  # the schedules the models were tuned with (models/MODELS.md); 20 epochs at 3e-3 otherwise
    social-gan) hyper=(--epochs 15 --lr 1e-3) ;;
    social-lstm) hyper=(--epochs 12 --lr 3e-3) ;;
    *) hyper=(--epochs 20 --lr 3e-3) ;;
  esac
  name=$m
  [ "$DATA" = dut ] || name="$m+$DATA"
  [ -z "${TWIN:-}" ] || { name="$name-twin"; hyper=(--epochs 10 --lr 1e-3); }
  for seed in ${SEEDS:-0 1 2}; do
    init=()
    [ -z "${TWIN:-}" ] || init=(--init-twin "seed-records/$TWIN-seed$seed.pt")
    record="seed-records/$name-seed$seed.json"
    if [ -f "$record" ]; then echo "recorded: $record"; continue; fi
    out="runs/dut-select/$name-seed$seed"
    last=$(( ${hyper[1]} - 1 ))
    if ! { [ -f "$out/run.json" ] && grep -q "\"epoch\": $last," "$out/run.json"; }; then
      nice -n 19 $PY -m pedcast_train.train --model "$m" --data "$DATA" --select-on select "${hyper[@]}" \
          --batch-peds 256 --seed "$seed" "${init[@]}" --out "$out" --resume > "$out.log" 2>&1 \
          || { echo "failed: $out (see $out.log)"; exit 1; }
    fi
    nice -n 19 $PY -m pedcast_train.seeds "$out" --record seed-records > /dev/null
    # The checkpoint too (16-128 KB): a later session exports the seed it ships without training it again.
    cp "$out/best.pt" "seed-records/$name-seed$seed.pt"
    cp "$out/run.json" "seed-records/$name-seed$seed.run.json"
    echo "$(date -u +%H:%M:%S) finished $out -> $record"
  done
done

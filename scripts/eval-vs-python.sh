#!/usr/bin/env bash
# `pedcast eval` against the training evaluator (training/pedcast_train/evaluate.py) on the real data of
# ../shared/data: DUT val for every models/*.onnx, and ETH/UCY test for the models of models/benchmarks/eth-ucy/<split>/.
# Both use seed 0 for the noise but different generators (ChaCha in Rust, torch in Python), so stochastic models
# differ by sampling noise; deterministic ones should agree to rounding. Writes bench/eval.md.
set -euo pipefail
cd "$(dirname "$0")/.."

DATA="${DATA:-../shared/data}"
OUT="${OUT:-bench/eval.md}"
BIN="${BIN:-target/release/pedcast}"
[[ -x "$BIN" ]] || { echo "build first: make build" >&2; exit 1; }
[[ -x .venv/bin/python ]] || { echo "no .venv: make venv" >&2; exit 1; }
[[ -d "$DATA" ]] || { echo "no $DATA" >&2; exit 1; }

row() { # label models_dir model format data_dir files py_data py_part
    local rust py
    if [[ -n "$6" ]]; then
        rust="$("$BIN" --log warn eval --models-dir "$2" --model "$3" --format "$4" --data "$5" --files "$6")"
    else
        rust="$("$BIN" --log warn eval --models-dir "$2" --model "$3" --format "$4" --data "$5")"
    fi
    py="$(cd training && ../.venv/bin/python -m pedcast_train.evaluate --onnx "../$2/$3.onnx" --data "$7" --part "$8" --root "../$DATA" | tail -n1)"
    py1="$(cd training && ../.venv/bin/python -m pedcast_train.evaluate --onnx "../$2/$3.onnx" --data "$7" --part "$8" --root "../$DATA" --seed 1 | tail -n1)"
    python3 - "$1" "$3" "$rust" "$py" "$py1" <<'PY'
import json, sys
label, model = sys.argv[1], sys.argv[2]
r, p, p1 = (json.loads(a) for a in sys.argv[3:6])
dev = lambda a, k: 100 * (a[k] / p[k] - 1)
print(f"| {label} | {model} | {r['pedestrians']} | {p['pedestrians']} | {r['ade']:.4f} | {p['ade']:.4f} | {dev(r, 'ade'):+.2f}% | {dev(p1, 'ade'):+.2f}% "
      f"| {r['fde']:.4f} | {p['fde']:.4f} | {dev(r, 'fde'):+.2f}% | {dev(p1, 'fde'):+.2f}% |")
PY
}

{
    echo "# pedcast eval vs the training evaluator"
    echo
    echo "Written by \`scripts/eval-vs-python.sh\` on $(date -u '+%Y-%m-%d %H:%M UTC'). Best-of-20 ADE/FDE in metres (minimum per"
    echo "pedestrian), 20-step windows as in training/pedcast_train/data.py. Rust: \`pedcast eval --format dut|eth-ucy --data DIR"
    echo "--model NAME\` (the service's validation, noise and inference per window). Python: \`python -m pedcast_train.evaluate"
    echo "--onnx FILE --data dut|eth-ucy/<split> --part val|test\`."
    echo
    echo "Δ Rust is Rust against Python seed 0; Δ seed 1 is Python seed 1 against Python seed 0, the spread that sampling"
    echo "noise alone gives."
    echo
    echo "| data | model | pedestrian-windows (Rust) | (Python) | ADE Rust | ADE Python | Δ Rust | Δ seed 1 | FDE Rust | FDE Python | Δ Rust | Δ seed 1 |"
    echo "|---|---|---|---|---|---|---|---|---|---|---|---|"
    for f in models/*.onnx; do
        m="$(basename "$f" .onnx)"
        row "DUT val" models "$m" dut "$DATA/dut" intersection_07,intersection_10,roundabout_02 dut val
    done
    for split in eth hotel univ zara1 zara2; do
        for f in models/benchmarks/eth-ucy/"$split"/*.onnx; do
            [[ -f "$f" ]] || continue
            m="$(basename "$f" .onnx)"
            row "ETH/UCY $split test" "models/benchmarks/eth-ucy/$split" "$m" eth-ucy "$DATA/eth-ucy/$split/test" "" "eth-ucy/$split" test
        done
    done
} >"$OUT"
cat "$OUT"

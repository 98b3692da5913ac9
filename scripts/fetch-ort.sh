#!/usr/bin/env bash
# Puts ONNX Runtime's shared library where pedcast looks for it by default (.ort/), taken out of the PyPI wheel:
# ort's own `download-binaries` needs the open internet, a package registry is all these machines reach.
set -euo pipefail

ROOT="$(cd "$(dirname "$0")/.." && pwd)"
VERSION="${ORT_VERSION:-$(cat "$ROOT/scripts/ort-version")}"
DEST="${ORT_DEST:-$ROOT/.ort}"
LIB="libonnxruntime.so.$VERSION"

if [[ -f "$DEST/$LIB" ]]; then
    echo "ONNX Runtime $VERSION already in $DEST/$LIB"
    exit 0
fi

PY="${PYTHON:-python3}"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
# pip is all this needs; where the system Python has none (Debian without python3-pip), a throwaway venv has one.
if ! "$PY" -m pip --version >/dev/null 2>&1; then
    "$PY" -m venv "$TMP/venv"
    PY="$TMP/venv/bin/python"
fi

# The wheel for this machine's Python first; an explicit manylinux x86_64 cp311 wheel when pip picks none.
if ! "$PY" -m pip download --quiet --no-deps "onnxruntime==$VERSION" -d "$TMP" 2>/dev/null; then
    "$PY" -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.11 \
        --platform manylinux_2_27_x86_64 --platform manylinux_2_28_x86_64 \
        "onnxruntime==$VERSION" -d "$TMP"
fi
WHEEL="$(ls "$TMP"/onnxruntime-"$VERSION"-*.whl | head -n1)"

mkdir -p "$DEST"
# A wheel is a zip; Python's zipfile saves depending on `unzip` being installed.
"$PY" - "$WHEEL" "$DEST" "$LIB" <<'PYEOF'
import shutil, sys, zipfile
wheel, dest, lib = sys.argv[1:]
with zipfile.ZipFile(wheel) as z:
    with z.open(f"onnxruntime/capi/{lib}") as src, open(f"{dest}/{lib}.part", "wb") as out:
        shutil.copyfileobj(src, out)
PYEOF
mv "$DEST/$LIB.part" "$DEST/$LIB"
echo "ONNX Runtime $VERSION installed at $DEST/$LIB (from $(basename "$WHEEL"))"

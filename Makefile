# pedcast: `make run` serves the shipped models on :8080, `make test` runs every test (Rust and Python).
# Both set up what they need first: ONNX Runtime from the PyPI wheel (scripts/fetch-ort.sh) and, for the tests,
# the Python environment .venv from training/requirements.txt, .venv-examples (grpcio, for
# examples/fleet_sim.py) from examples/requirements.txt, and .venv-conformance (schemathesis, for
# tests/conformance.rs) from tests/conformance/requirements.txt.

PYTHON ?= python3
ORT_VERSION := $(shell cat scripts/ort-version)
ORT_LIB := .ort/libonnxruntime.so.$(ORT_VERSION)
VENV_STAMP := .venv/.installed
EXAMPLES_VENV_STAMP := .venv-examples/.installed
CONFORMANCE_VENV_STAMP := .venv-conformance/.installed
CARGO ?= cargo

.PHONY: run test lint build ort venv venv-examples venv-conformance rust-test py-test bench examples clean-ort

run: build
	./target/release/pedcast serve

test: ort venv venv-examples venv-conformance
	$(CARGO) test
	.venv/bin/python -m pytest training/tests -q

build: ort
	$(CARGO) build --release

# The habits CI keeps (.ci/run): formatted, no clippy warnings, ruff-clean training code.
lint: venv
	$(CARGO) fmt --check
	$(CARGO) clippy --all-targets -- -D warnings
	.venv/bin/ruff check training

ort: $(ORT_LIB)

$(ORT_LIB):
	PYTHON=$(PYTHON) scripts/fetch-ort.sh

venv-examples: $(EXAMPLES_VENV_STAMP)

$(EXAMPLES_VENV_STAMP): examples/requirements.txt
	test -x .venv-examples/bin/python || $(PYTHON) -m venv .venv-examples
	.venv-examples/bin/python -m pip install --quiet --upgrade pip
	.venv-examples/bin/python -m pip install --quiet -r examples/requirements.txt
	touch $@

venv-conformance: $(CONFORMANCE_VENV_STAMP)

$(CONFORMANCE_VENV_STAMP): tests/conformance/requirements.txt
	test -x .venv-conformance/bin/python || $(PYTHON) -m venv .venv-conformance
	.venv-conformance/bin/python -m pip install --quiet --upgrade pip
	.venv-conformance/bin/python -m pip install --quiet -r tests/conformance/requirements.txt
	touch $@

venv: $(VENV_STAMP)

$(VENV_STAMP): training/requirements.txt
	test -x .venv/bin/python || $(PYTHON) -m venv .venv
	.venv/bin/python -m pip install --quiet --upgrade pip
	.venv/bin/python -m pip install --quiet -r training/requirements.txt
	touch $@

# Load test of pedcast against the Python reference server of ../shared/bench (needs wrk and ../shared).
bench: build
	scripts/bench.sh

# The example scenes, from the synthetic scene generator.
examples: build
	./target/release/pedcast synth --pedestrians 12 --vehicles 6 --seed 1 -o examples/typical.json
	./target/release/pedcast synth --pedestrians 150 --vehicles 40 --seed 2 -o examples/crowded.json
	./target/release/pedcast synth --pedestrians 12 --vehicles 6 --seed 3 --hz 10 -o examples/typical-10hz.json

clean-ort:
	rm -rf .ort

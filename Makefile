# pedcast: `make run` serves the shipped models on :8080 (flags in ARGS="…"), `make test` runs every test (Rust and Python),
# `make check` the fast loop (layers, lint, unit and in-process tests).
# Both set up what they need first: ONNX Runtime from the PyPI wheel (scripts/fetch-ort.sh) and, for the tests,
# the Python environment .venv from training/requirements.txt, .venv-examples (grpcio, for
# examples/fleet_sim.py) from examples/requirements.txt, and .venv-conformance (schemathesis, for
# tests/it/conformance.rs) from tests/conformance/requirements.txt, and .venv-v2 (tritonclient and onnxruntime, for
# tests/it/v2.rs) from tests/v2/requirements.txt, and .venv-av2 (Argoverse 2's metrics, for tests/it/av2.rs) from
# tests/av2/requirements.txt.

PYTHON ?= python3
ORT_VERSION := $(shell cat scripts/ort-version)
ORT_LIB := .ort/libonnxruntime.so.$(ORT_VERSION)
VENV_STAMP := .venv/.installed
EXAMPLES_VENV_STAMP := .venv-examples/.installed
CONFORMANCE_VENV_STAMP := .venv-conformance/.installed
V2_VENV_STAMP := .venv-v2/.installed
AV2_VENV_STAMP := .venv-av2/.installed
CLIENT_VENV_STAMP := .venv-client/.installed
SUMO_VENV_STAMP := .venv-sumo/.installed
CARGO ?= cargo

.PHONY: run test check system-packages soak lint fuzz fuzz-tool build ort venv venv-examples venv-conformance venv-v2 venv-av2 venv-sumo venv-client bench-v2 test-build training-test bench examples clean-ort image deploy-test venv-deploy k8s-check base-image ci-build fuzz-build bench-answers bench-batching bench-compression bench-crowds bench-grpc bench-heap bench-sessions help

# ARGS: flags for `pedcast serve`, e.g. make run ARGS="--http-addr 127.0.0.1:8081 --grpc-addr 127.0.0.1:50052".
ARGS ?=

run: build ## serve the shipped models (release build): REST :8080, gRPC :50051; flags in ARGS
	./target/release/pedcast serve $(ARGS)

# A check that cannot run on this machine says why and adds a line to target/tmp/skipped.txt (tests/it/common:
# `skip`); the lines and their count are printed after the run, whatever its outcome.
SKIPPED := $(or $(CARGO_TARGET_DIR),target)/tmp/skipped.txt
# What cargo test needs, made side by side with the training tests (one sub-make, a job each): the test build keeps
# about one of the two cores busy (the crate and the test binary compile one after another), pip's installs and
# pytest the other. Then cargo test, with the machine to itself.
TEST_SETUP := ort venv venv-examples venv-conformance venv-v2 venv-av2 venv-sumo venv-client test-build training-test
test: system-packages ## every test: the system packages, ONNX Runtime, the environments, then cargo test and training/tests
	$(MAKE) --no-print-directory -j$(words $(TEST_SETUP)) $(TEST_SETUP)
	rm -f $(SKIPPED)
	$(CARGO) test; status=$$?; scripts/skipped.sh $(SKIPPED); exit $$status

# The training code's tests (pytest; make test runs them).
training-test: venv ## the training code's tests (pytest)
	.venv/bin/python -m pytest training/tests -q

# The Debian packages the tests need (scripts/system-packages.sh): installed where this user can (root, or
# passwordless sudo), else the exact command to run is printed and make stops here, before anything builds.
system-packages: ## install the Debian packages the tests need, or print the apt-get command
	scripts/system-packages.sh install test

# The fast loop (docs/development.md, "Tests"): the layer check, lint, the unit tests and the integration tests that run the
# server in-process (every `in_process` module of tests/it, found by name: no list to keep), with the helpers'
# own tests, the layer test, the fuzz corpus and the docs' checks (tests/it/docs.rs); without the tests that need the binary, schemathesis's runs
# (tests/it/conformance.rs: about 80 s beside the other tests), the Python training tests or the container. `make test` is the whole suite.
check: system-packages ort venv venv-v2 lint ## the fast loop: layers, lint, unit tests and the in-process integration tests
	$(CARGO) test --lib
	$(CARGO) test --test it -- in_process:: helpers:: layers:: fuzz_corpus:: docs::

# Every test target built (the library's unit tests, tests/it, tests/alone, the examples), nothing run.
test-build: ort ## build every test target and the examples, run nothing
	$(CARGO) test --no-run

# Memory under 2 x 10 minutes of mixed load, without and with scraping (bench/soak.md; needs wrk, jq, ../shared).
soak: build ## memory under 2 x 10 minutes of mixed load (bench/soak.md)
	scripts/soak.sh

build: ort ## the release build (target/release/pedcast)
	$(CARGO) build --release

# The container image pedcast:latest from docker/Dockerfile, with podman or docker, whichever works here
# (docker/engine.sh); where no registry answers, docker/base-images.sh makes the Debian base with debootstrap.
image: build base-image ## the container image pedcast:latest (podman or docker)
	docker/build-image.sh

base-image: ## debian:bookworm-slim made locally where no registry answers
	docker/base-images.sh

# .ci/run's first step: what its later steps build and install, side by side (one sub-make, a job each), with the
# checks that measure nothing (lint, k8s-check). A cargo build keeps about one of the two cores busy on its own (a
# few large crates compile one after another), so the release build (for the image), the fuzzers' instrumented
# build and the debug one (clippy's check first: cargo locks a profile's folder, and they share target/debug) fill
# both cores together, while pip, debootstrap and apt wait on the disk and the network beside them. The steps after
# it (fuzz, deploy-test, test) then only run, on a quiet machine.
CI_BUILD := lint k8s-check image fuzz-build venv-deploy $(filter-out training-test,$(TEST_SETUP))
ci-build: ## everything .ci/run builds and installs, side by side, with lint and k8s-check
	$(MAKE) --no-print-directory -j$(words $(CI_BUILD)) $(CI_BUILD)

# The image and the compose stack (3 replicas behind HAProxy) under REST and gRPC load, with a replica killed and
# another rolled: 0 failed requests, 0 lost predictions (docker/deploy-test.py; docs/deploy.md). Needs podman
# (or docker) with compose, wrk, and root or rootless podman set up.
deploy-test: image venv-examples venv-deploy ## the image and 3 replicas behind HAProxy and nginx under load, killed and rolled
	$(CARGO) build --example grpc_load --example fleet_session
	.venv-examples/bin/python docker/deploy-test.py

# podman-compose from PyPI (pinned in docker/requirements.txt): Debian bookworm's 1.0.3 ignores stop_grace_period
# and stops containers with a 1 s timeout on `down`, which would cut the drain short. docker/engine.sh prefers it.
DEPLOY_VENV_STAMP := .venv-deploy/.installed
venv-deploy: $(DEPLOY_VENV_STAMP) ## .venv-deploy: podman-compose 1.6.0

$(DEPLOY_VENV_STAMP): docker/requirements.txt
	test -x .venv-deploy/bin/python || $(PYTHON) -m venv .venv-deploy
	.venv-deploy/bin/python -m pip install --quiet -r docker/requirements.txt
	touch $@

# The Kubernetes manifests of docker/k8s, checked offline (docker/k8s/README.md): yamllint, strict schemas, drain
# arithmetic, checkov.
k8s-check: ## the Kubernetes manifests of docker/k8s, checked offline
	PYTHON=$(PYTHON) docker/k8s/check.sh

# The habits CI keeps (.ci/run): imports in layers (scripts/layers.py), formatted (the fuzz crate too), no clippy
# warnings, ruff-clean Python (training, the schemathesis hooks, the V2 check, docker/, the layer check, the SUMO bridge).
lint: venv ## the layer check, rustfmt, clippy, ruff
	python3 scripts/layers.py
	$(CARGO) fmt --check
	$(CARGO) fmt --check --manifest-path fuzz/Cargo.toml
	$(CARGO) clippy --all-targets -- -D warnings
	.venv/bin/ruff check training tests/conformance tests/v2 tests/av2 docker scripts/layers.py scripts/modes_report.py scripts/joint_report.py scripts/conflicts_report.py scripts/ellipses_report.py scripts/bench/crowds.py clients/sumo clients/python

# The fuzz targets of fuzz/ (docs/development.md, "Fuzzing and conformance"), side by side, each for FUZZ_SECONDS from the
# committed corpus fuzz/corpus/<target>, which is only read: new inputs go to fuzz/target/corpus/<target>, a
# failing input to fuzz/artifacts/<target>/ and fails the run (scripts/fuzz.sh). --sanitizer none is what runs on
# stable Rust without RUSTC_BOOTSTRAP: the sanitizers need nightly's -Zsanitizer, libFuzzer's coverage
# instrumentation does not. .ci/run runs this.
CARGO_FUZZ_VERSION := 0.13.2
FUZZ_SECONDS ?= 45
FUZZ_TARGETS := rest_json grpc_proto

fuzz: fuzz-tool ## the fuzz targets for FUZZ_SECONDS each
	FUZZ_SECONDS=$(FUZZ_SECONDS) CARGO=$(CARGO) scripts/fuzz.sh $(FUZZ_TARGETS)

# The targets' build alone (make fuzz does it first).
fuzz-build: fuzz-tool ## the fuzz targets' build alone
	CARGO=$(CARGO) scripts/fuzz.sh --build-only

# libfuzzer-sys compiles libFuzzer's C++ sources: it needs a C++ compiler (.ci/run installs g++).
fuzz-tool: ## install the pinned cargo-fuzz if missing
	$(CARGO) fuzz --version 2>/dev/null | grep -qx 'cargo-fuzz $(CARGO_FUZZ_VERSION)' || \
		$(CARGO) install cargo-fuzz --locked --version $(CARGO_FUZZ_VERSION)

ort: $(ORT_LIB) ## ONNX Runtime from the PyPI wheel into .ort/

$(ORT_LIB):
	PYTHON=$(PYTHON) scripts/fetch-ort.sh

venv-examples: $(EXAMPLES_VENV_STAMP) ## .venv-examples: grpcio, grpcurl and the Python client, for the examples

$(EXAMPLES_VENV_STAMP): examples/requirements.txt clients/python/pyproject.toml $(wildcard clients/python/src/pedcast_client/*.py clients/python/src/pedcast_client/proto/*.py)
	test -x .venv-examples/bin/python || $(PYTHON) -m venv .venv-examples
	.venv-examples/bin/python -m pip install --quiet --upgrade pip
	.venv-examples/bin/python -m pip install --quiet -r examples/requirements.txt
	touch $@

venv-conformance: $(CONFORMANCE_VENV_STAMP) ## .venv-conformance: schemathesis

$(CONFORMANCE_VENV_STAMP): tests/conformance/requirements.txt
	test -x .venv-conformance/bin/python || $(PYTHON) -m venv .venv-conformance
	.venv-conformance/bin/python -m pip install --quiet --upgrade pip
	.venv-conformance/bin/python -m pip install --quiet -r tests/conformance/requirements.txt
	touch $@

# tests/it/v2.rs runs tests/v2/check.py (the Open Inference Protocol through the real tritonclient) from this environment.
venv-v2: $(V2_VENV_STAMP) ## .venv-v2: tritonclient and onnxruntime, for the Open Inference Protocol tests

$(V2_VENV_STAMP): tests/v2/requirements.txt
	test -x .venv-v2/bin/python || $(PYTHON) -m venv .venv-v2
	.venv-v2/bin/python -m pip install --quiet --upgrade pip
	.venv-v2/bin/python -m pip install --quiet -r tests/v2/requirements.txt
	touch $@

# tests/it/av2.rs runs tests/av2/check.py (Argoverse 2's metric functions) from this environment: av2 without its
# dependencies (they would pull torch with CUDA), and exactly the packages its metrics import needs.
venv-av2: $(AV2_VENV_STAMP) ## .venv-av2: Argoverse 2's metric functions

$(AV2_VENV_STAMP): tests/av2/requirements.txt
	test -x .venv-av2/bin/python || $(PYTHON) -m venv .venv-av2
	.venv-av2/bin/python -m pip install --quiet --upgrade pip
	.venv-av2/bin/python -m pip install --quiet --no-deps -r tests/av2/requirements.txt
	touch $@

# tests/it/python_client.rs runs clients/python/tests (pytest) from this environment, made from the package as users
# get it: `python -m build` (pypa/build and setuptools pinned in clients/python/requirements-build.txt, in a venv of
# their own under target/, --no-isolation so that those pins are the backend) writes the sdist, then the wheel from
# that sdist, into $(CLIENT_DIST)/dist, from a copy of the package's files in $(CLIENT_DIST)/tree (so that nothing is
# written into the source tree, where venv-examples and venv-sumo's `pip install ./clients/python` build beside it);
# then a new, empty .venv-client gets the wheel alone with its declared dependencies (versions from
# the test pins), which must import without matplotlib (plot is an extra) and pass `pip check`; then the exact test
# pins of requirements-test.txt (pytest, grpcio-tools for the stub check, matplotlib for the plot test).
# clients/python/tests/test_package.py checks that what is installed is that wheel, with the stubs and py.typed, and
# that the sdist holds the same sources. Made again when the package's files change.
CLIENT_DIST := $(or $(CARGO_TARGET_DIR),target)/python-client
venv-client: $(CLIENT_VENV_STAMP) ## .venv-client: the Python client's wheel (python -m build), then its test pins

$(CLIENT_VENV_STAMP): clients/python/requirements-test.txt clients/python/requirements-build.txt clients/python/pyproject.toml clients/python/README.md $(wildcard clients/python/src/pedcast_client/*.py clients/python/src/pedcast_client/proto/*.py*)
	test -x $(CLIENT_DIST)/build-venv/bin/python || $(PYTHON) -m venv $(CLIENT_DIST)/build-venv
	$(CLIENT_DIST)/build-venv/bin/python -m pip install --quiet -r clients/python/requirements-build.txt
	rm -rf $(CLIENT_DIST)/dist $(CLIENT_DIST)/tree
	mkdir -p $(CLIENT_DIST)/tree
	tar -C clients/python --exclude=__pycache__ --exclude='*.egg-info' --exclude=build -cf - pyproject.toml README.md src tests | tar -C $(CLIENT_DIST)/tree -xf -
	$(CLIENT_DIST)/build-venv/bin/python -m build --no-isolation --outdir $(CLIENT_DIST)/dist $(CLIENT_DIST)/tree >$(CLIENT_DIST)/build.log || { cat $(CLIENT_DIST)/build.log; exit 1; }
	rm -rf .venv-client
	$(PYTHON) -m venv .venv-client
	.venv-client/bin/python -m pip install --quiet --upgrade pip
	.venv-client/bin/python -m pip install --quiet -c clients/python/requirements-test.txt $(CLIENT_DIST)/dist/pedcast_client-*.whl
	.venv-client/bin/python -m pip check
	cd / && $(CURDIR)/.venv-client/bin/python -c "import sys, pedcast_client; assert 'matplotlib' not in sys.modules; print('venv-client: wheel', pedcast_client.__file__)"
	.venv-client/bin/python -m pip install --quiet -r clients/python/requirements-test.txt
	touch $@

# tests/it/sumo.rs runs clients/sumo/bridge.py (SUMO through libsumo as a Session client) from this environment. libsumo
# and traci come with Debian's sumo package for Debian's own python3 (scripts/system-packages.sh installs both), so
# the environment is made by /usr/bin/python3, not $(PYTHON), and sees its site-packages; then the pins and the
# client library ./clients/python.
venv-sumo: $(SUMO_VENV_STAMP) ## .venv-sumo: Debian's python3 with libsumo, and the Python client

$(SUMO_VENV_STAMP): clients/sumo/requirements.txt $(wildcard clients/python/pyproject.toml clients/python/src/pedcast_client/*.py clients/python/src/pedcast_client/proto/*.py)
	test -x .venv-sumo/bin/python || /usr/bin/python3 -m venv --system-site-packages .venv-sumo
	.venv-sumo/bin/python -m pip install --quiet --upgrade pip
	.venv-sumo/bin/python -m pip install --quiet -r clients/sumo/requirements.txt
	.venv-sumo/bin/python -m pip install --quiet ./clients/python
	touch $@

venv: $(VENV_STAMP) ## .venv: the training environment (training/requirements.txt)

$(VENV_STAMP): training/requirements.txt
	test -x .venv/bin/python || $(PYTHON) -m venv .venv
	.venv/bin/python -m pip install --quiet --upgrade pip
	.venv/bin/python -m pip install --quiet -r training/requirements.txt
	touch $@

# Load test of pedcast against the Python reference server of ../shared/bench (needs wrk and ../shared).
bench: build ## load test against the Python reference (bench/results.md)
	scripts/bench/results.sh

# pedcast's V2 infer beside Seldon MLServer on the same ONNX file and body (needs wrk, ../shared/bench/mlserver and
# .venv-mls; bench/results-v2.md).
bench-v2: build ## V2 infer beside Seldon MLServer (bench/results-v2.md)
	scripts/bench/v2.sh

# The other benchmarks of scripts/bench/, one target each (bench/README.md says what each measures). Each writes
# its file under bench/ and needs wrk, and most ../shared/bench; the ones that load gRPC build their example first.
bench-answers: build ## what an answer costs by what it carries (bench/answers.md)
	$(CARGO) build --release --example grpc_load
	scripts/bench/answers.sh

bench-batching: build ## batching on against off, per model (bench/batching.md)
	scripts/bench/batching.sh

bench-compression: build ## answers plain, in gzip and in zstd (bench/compression.md)
	scripts/bench/compression.sh

bench-crowds: build ## cost against scene size, per model family (bench/crowds.md, bench/crowds.svg)
	$(PYTHON) scripts/bench/crowds.py

bench-grpc: build ## gRPC beside REST (bench/results-grpc.md)
	$(CARGO) build --release --example grpc_load
	scripts/bench/grpc.sh

bench-heap: build ## huge pages for large tensors against none (bench/heap.md)
	scripts/bench/heap.sh

bench-sessions: build ## sessions beside PredictStream (bench/sessions.md)
	$(CARGO) build --release --example fleet_session
	scripts/bench/sessions.sh

# The example scenes, from the synthetic scene generator.
examples: build ## rewrite the example scenes of examples/
	./target/release/pedcast synth --pedestrians 12 --vehicles 6 --seed 1 -o examples/typical.json
	./target/release/pedcast synth --pedestrians 150 --vehicles 40 --seed 2 -o examples/crowded.json
	./target/release/pedcast synth --pedestrians 12 --vehicles 6 --seed 3 --hz 10 -o examples/typical-10hz.json

clean-ort: ## remove .ort/
	rm -rf .ort

# Every target with its line: the `## ` text after each target's prerequisites (tests/it/docs.rs checks that
# every target has one).
help: ## this list
	@awk -F ':[^#]*## ' '/^[a-zA-Z0-9_-]+:[^=]*## / { printf "  %-18s %s\n", $$1, $$2 }' $(MAKEFILE_LIST)

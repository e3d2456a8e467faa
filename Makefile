# kdfvote developer tasks. `make help` lists them.
# Python dependencies (torch is ~3 GB) live in one cached virtual environment, made once.
VENV ?= $(HOME)/.cache/kdfvote/venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.kdfvote-deps-$(shell cat pyproject.toml | sha1sum | cut -c1-12)
# `make demo` runs in a venv of its own with what a user installs for inference, no torch:
# pip install ".[onnx]" (editable, so Python edits show at once; Rust edits rebuild it).
DEMO_VENV ?= $(HOME)/.cache/kdfvote/venv-demo
DEMO_STAMP := $(DEMO_VENV)/.kdfvote-demo-$(shell cat pyproject.toml | sha1sum | cut -c1-12)
RUST_SOURCES := Cargo.toml Cargo.lock $(wildcard rust/*/Cargo.toml rust/*/src/*.rs rust/*/src/*/*.rs)

.DEFAULT_GOAL := help
.PHONY: help venv build-dev test test-rust test-python lint wheel sdist bench demo clean

help: ## show this help
	@grep -E '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-12s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev]"
	@rm -f $(VENV)/.kdfvote-deps-*
	@touch $@

venv: $(STAMP) ## create the cached venv with every dependency (once)

build-dev: $(STAMP) ## build the Rust extension into the source tree (editable install)
	@rm -f python/kdfvote/_core*.so  # a stale build would shadow the new one
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .

test-rust: ## cargo tests of the pure-Rust core
	cargo test --workspace --exclude kdfvote-py

test-python: build-dev ## pytest (hypothesis property tests, accuracy, data, network)
	$(PY) -m pytest -q

test: test-rust test-python ## the whole suite: cargo test + pytest

lint: build-dev ## cargo fmt --check, clippy -D warnings, ruff check + format --check, mypy, stubtest
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests bench tools
	$(VENV)/bin/ruff format --check python tests bench tools
	$(PY) -m mypy python/kdfvote
	$(PY) -m mypy.stubtest kdfvote._core

wheel: $(STAMP) ## dist/: the abi3 manylinux_2_17 wheel (maturin --zig), checked by auditwheel show
	$(PY) tools/build_dist.py wheel --out dist

sdist: $(STAMP) ## dist/: the source distribution (Rust sources, Cargo.lock, LICENSE)
	$(PY) tools/build_dist.py sdist --out dist

bench: build-dev ## benchmarks: vote, renderer, training speed (tables + bench/results/*.json)
	$(PY) bench/vote.py
	@for b in bench/render.py bench/train_speed.py; do test ! -f $$b || $(PY) $$b || exit 1; done

$(DEMO_STAMP): pyproject.toml $(RUST_SOURCES)
	@test -x $(DEMO_VENV)/bin/python || python3 -m venv $(DEMO_VENV)
	$(DEMO_VENV)/bin/python -m pip install -q --upgrade pip
	$(DEMO_VENV)/bin/python -m pip install -q -e ".[onnx]"
	@rm -f $(DEMO_VENV)/.kdfvote-demo-*
	@touch $@

demo: $(DEMO_STAMP) ## the quickstart: a torch-free venv with pip install ".[onnx]" (once), then kdfvote demo
	$(DEMO_VENV)/bin/kdfvote demo

clean: ## remove build outputs (not the cached venv)
	cargo clean
	rm -rf python/kdfvote/_core*.so dist build .pytest_cache .hypothesis

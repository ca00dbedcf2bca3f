# violin_lightning: `make help` lists the targets.
SHELL := /bin/bash
.DEFAULT_GOAL := help

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# The locked versions the tests were run with (every package but torch, which TORCH_SPEC pins); `make lock`
# re-resolves them. They hold for the Python they were resolved on (the file's first line says which).
LOCK := constraints.txt
# The stamp is keyed on pyproject.toml's and the lock's content: setup is a no-op until either changes.
STAMP := $(VENV)/.stamp-$(shell cat pyproject.toml $(LOCK) 2>/dev/null | sha256sum | cut -c1-16)
# The CPU build of torch, from the local wheel store (see README, "Using your own torch").
TORCH_SPEC ?= torch==2.13.0

EXPERIMENT ?= demo
ARGS ?=
AUDIO ?=
CKPT ?= runs/m/latest.ckpt

.PHONY: help setup demo data prepare import train-a train-t train-m ablate study results evaluate generate transcribe \
        eval-transcription basic-pitch tensorboard \
        test test-full bench lint format gpu-check lock clean

help: ## Show this help
	@awk 'BEGIN {FS = ":.*## "} /^[a-zA-Z_-]+:.*## / {printf "  \033[36m%-12s\033[0m %s\n", $$1, $$2}' $(MAKEFILE_LIST)

$(STAMP): pyproject.toml $(LOCK)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_SPEC)"
	@lockpy=$$(sed -n '1s/^# python \([0-9.]*\).*/\1/p' $(LOCK)); \
	if [ "$$($(PY) -c 'import sys; print("%d.%d" % sys.version_info[:2])')" = "$$lockpy" ]; then \
	  echo "$(PY) -m pip install -q -c $(LOCK) -e .[dev]"; $(PY) -m pip install -q -c $(LOCK) -e ".[dev]"; \
	else \
	  echo "note: $(LOCK) was resolved on Python $$lockpy; installing the newest versions pyproject.toml allows"; \
	  $(PY) -m pip install -q -e ".[dev]"; \
	fi
	@rm -f $(VENV)/.stamp-*
	@touch $@

setup: $(STAMP) ## Create .venv and install the package (editable, with dev tools); no-op when up to date

demo: setup ## The whole experiment at demo scale on the synthetic violinist (data, A, judge A, M, λ arms, table)
	$(PY) -m violin_lightning.commands.demo $(ARGS)

data: setup ## Synthesise the default dataset of takes into data/synthetic
	$(VENV)/bin/violin-synth data/synthetic $(ARGS)

prepare: setup ## Prepare the feature cache (mel, rolls, violin-local motion) for data/synthetic
	$(VENV)/bin/violin-prepare --data-dir data/synthetic --cache-dir cache $(ARGS)

import: setup ## Import recordings (C3D/TRC/BVH + audio + MIDI) into takes: ARGS="recordings/ --out data/imported"
	@test -n "$(ARGS)" || { echo 'usage: make import ARGS="<recording or folder> [--out data/imported] [violin-import options]"'; exit 2; }
	$(VENV)/bin/violin-import $(ARGS)

train-a: setup ## Train A (motion -> MIDI) on the demo experiment, then test; links runs/a/latest.ckpt
	$(VENV)/bin/violin-train-a experiment=$(EXPERIMENT) $(ARGS)

train-t: setup ## Train T (audio -> MIDI, the transcriber of guided generation), then test; links runs/t/latest.ckpt
	$(VENV)/bin/violin-train-t experiment=$(EXPERIMENT) $(ARGS)

train-m: setup ## Train M (audio -> motion) on the demo experiment; links runs/m/latest.ckpt
	$(VENV)/bin/violin-train-m experiment=$(EXPERIMENT) $(ARGS)

ablate: setup ## λ_ARD ablation: phase-2 arms branched from one phase-1 checkpoint, one table
	$(PY) -m violin_lightning.commands.ablate experiment=$(EXPERIMENT) $(ARGS)

study: setup ## Guided generation in depth (hours on 2 cores; after make demo): seeds, compute scaling, every lever
	$(PY) -m violin_lightning.commands.study --experiment $(EXPERIMENT) $(ARGS)

results: setup ## Regenerate docs/results.md's marked tables from runs/ (ARGS="--check" compares, "--partial" skips absent runs)
	$(VENV)/bin/violin-results $(ARGS)

evaluate: setup ## Evaluate an M checkpoint on the test split (Table 1 layout): CKPT=...
	$(VENV)/bin/violin-evaluate experiment=$(EXPERIMENT) ckpt=$(CKPT) $(ARGS)

generate: setup ## Generate motion from an audio file: AUDIO=path.wav [CKPT=...]
	@test -n "$(AUDIO)" || { echo "usage: make generate AUDIO=path/to/audio.wav [CKPT=runs/m/latest.ckpt]"; exit 2; }
	$(VENV)/bin/violin-generate audio="$(AUDIO)" ckpt=$(CKPT) $(ARGS)

transcribe: setup ## The notes of an audio file as MIDI, read by T: AUDIO=path.wav [ARGS="out=notes.mid source=tracker"]
	@test -n "$(AUDIO)" || { echo 'usage: make transcribe AUDIO=path/to/audio.wav [ARGS="out=notes.mid source=t|tracker"]'; exit 2; }
	$(VENV)/bin/violin-transcribe audio="$(AUDIO)" $(ARGS)

eval-transcription: setup ## T, the tracker and basic-pitch on timbres, rooms and mixes T never heard, and the guided motion (after make demo; hours on 2 cores, ARGS="motion=false" ~35 min)
	$(PY) -m violin_lightning.commands.eval_transcription experiment=$(EXPERIMENT) $(ARGS)

basic-pitch: setup ## Optional: install basic-pitch (ONNX, no TensorFlow) for make eval-transcription's basic-pitch columns
	$(VENV)/bin/pip install -q --no-deps basic-pitch==0.4.0
	$(VENV)/bin/pip install -q onnxruntime resampy==0.4.3

tensorboard: setup ## Open TensorBoard on runs/
	$(VENV)/bin/tensorboard --logdir runs --bind_all

test: setup ## Run the default test suite (under ~10 minutes on 2 cores)
	$(VENV)/bin/pytest -q

test-full: setup ## Run every test, slow ones included
	$(VENV)/bin/pytest -q -m "slow or not slow"

bench: setup ## Run the benchmarks (speed, memory, training throughput and MFU) and print their tables; ARGS="train" for one
	$(PY) -m benchmarks.run $(ARGS)

lint: setup ## ruff check (the rules in pyproject.toml)
	$(VENV)/bin/ruff check .

format: setup ## Apply ruff's fixes and formatting
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

gpu-check: setup ## The paper config's first steps at full size on a GPU: ms/step, samples/s, peak memory, MFU (< 5 min)
	$(PY) -m violin_lightning.commands.gpu_check $(ARGS)

lock: ## Re-resolve constraints.txt, the locked versions, in a fresh venv from pyproject.toml (then run make test)
	rm -rf .venv-lock && $(PYTHON) -m venv .venv-lock
	.venv-lock/bin/pip install -q --upgrade pip
	.venv-lock/bin/pip install -q "$(TORCH_SPEC)"
	.venv-lock/bin/pip install -q -e ".[dev]"
	{ .venv-lock/bin/python -c 'import sys; print("# python %d.%d: the versions make setup installs (every package but torch, pinned by TORCH_SPEC); make lock writes this file" % sys.version_info[:2])'; \
	  .venv-lock/bin/pip freeze --exclude-editable | grep -v -i -E '^(torch|pip|setuptools|wheel)=='; } > $(LOCK).tmp
	mv $(LOCK).tmp $(LOCK) && rm -rf .venv-lock
	@echo "$(LOCK) rewritten; make setup installs it on the next call"

clean: ## Remove caches, runs and build artefacts (keeps .venv and data)
	rm -rf runs outputs multirun cache .pytest_cache .ruff_cache build *.egg-info
	find . -name __pycache__ -type d -prune -not -path "./$(VENV)/*" -exec rm -rf {} +

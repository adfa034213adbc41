# Every target installs what it needs into .venv first, so a fresh machine needs only python3.
VENV ?= .venv
PY := $(VENV)/bin/python
NWM := $(VENV)/bin/nwm

.PHONY: install serve demo test test-fast world checkpoints bench clean

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	# torch first, pinned: this version is a CPU build on local disk; an open range may pull CUDA.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test,browser]'
	touch $@

install: $(VENV)/.installed

# The main job: the explorer on the shipped embedded checkpoint, at http://127.0.0.1:8000/
serve: install
	$(NWM) serve --compile

# A rollout of the shipped model along held-out paths, truth above imagination, to a PNG.
demo: install
	$(NWM) rollout --out docs/rollout.png

test: install
	$(PY) -m pytest -q

test-fast: install
	$(PY) -m pytest -q -m "not slow"

# The embedded-world dataset the shipped models are trained on.
world: install
	$(NWM) world make --out data/embedded

# Reproduce the shipped checkpoints: train (hours on a 2-core CPU; resumable: run it again to continue),
# evaluate and ship them. The world model ran its 16,000-step schedule, then continued with the cosine
# restarted to 24,000 steps (the second train line).
checkpoints: world
	$(NWM) train autoencoder configs/embedded_autoencoder.yaml
	$(NWM) train world-model configs/embedded_world_model.yaml
	$(NWM) train world-model configs/embedded_world_model.yaml --set train.total_steps=24000
	$(NWM) train policy configs/embedded_nomad.yaml
	$(NWM) ship embedded-ti
	$(NWM) eval --model embedded-ti --compile --precision auto --rollout-blocks 1 4 8 --out runs/eval-embedded-ti
	$(NWM) ship embedded-ti --eval runs/eval-embedded-ti/eval.json
	$(NWM) ship-policy nomad-tiny

# Every user-facing workload on the fast path beside the official protocol (bench/results/suite.json).
bench: install
	$(PY) bench/bench_suite.py

clean:
	rm -rf $(VENV) .pytest_cache

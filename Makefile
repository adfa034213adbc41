# Every target installs what it needs into .venv first, so a fresh machine needs only python3.
VENV ?= .venv
PY := $(VENV)/bin/python
NWM := $(VENV)/bin/nwm

.PHONY: install serve demo test test-fast screenshots world checkpoints bullet bench clean

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	# torch first, pinned: this version is a CPU build on local disk; an open range may pull CUDA.
	$(PY) -m pip install -q torch==2.13.0
	# official: diffusers, so that the suite runs the official model's real path (SD-VAE included)
	$(PY) -m pip install -q -e '.[test,browser,official]'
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

# The docs' screenshots (docs/screenshots/*.png): the browser test's tour in headless Chromium. Tests never
# write them, so a checkout stays clean after its own test run.
screenshots: install
	$(PY) tools/screenshots.py --out docs/screenshots

# The embedded-world dataset the shipped models are trained on.
world: install
	$(NWM) world make --out data/embedded

# Reproduce the shipped checkpoints: train (hours on a 2-core CPU; resumable: run it again to continue),
# evaluate and ship them. The world model ran its 16,000-step schedule, continued with the cosine
# restarted to 24,000 steps (the second train line), then was fine-tuned at a lower rate for 9,000 steps
# (a cosine to 12,000 for 4,750 steps, then shortened to end at 9,000), again, from that, for 6,000
# (a cosine to 9,000 for 1,750 steps, then shortened to end at 6,000), and a third time, from that, for
# 8,000 (a cosine to 6,000 for 750 steps, then lengthened to end at 8,000). Last, the autoencoder's decoder
# is fine-tuned on that world model's rollouts, its encoder (the world model's latents) frozen.
latest_of = runs/$(1)/checkpoints/latest.pt
# a fine-tune run named $(1) that starts from run $(2)'s latest weights
WM_TUNE_FROM = --set run_name=$(1) --set from_checkpoint=$(call latest_of,$(2)) --set latents_dir=runs/embedded-wm \
	--set train.lr=1e-4 --set train.warmup=200
WM_TUNE := $(call WM_TUNE_FROM,embedded-wm-cont,embedded-wm)
WM_TUNE2 := $(call WM_TUNE_FROM,embedded-wm-cont2,embedded-wm-cont)
WM_TUNE3 := $(call WM_TUNE_FROM,embedded-wm-cont3,embedded-wm-cont2)
SHIPPED_WM := $(call latest_of,embedded-wm-cont3)
SHIPPED_AE := $(call latest_of,embedded-decoder)
checkpoints: world
	$(NWM) train autoencoder configs/embedded_autoencoder.yaml
	$(NWM) train world-model configs/embedded_world_model.yaml
	$(NWM) train world-model configs/embedded_world_model.yaml --set train.total_steps=24000
	$(NWM) train world-model configs/embedded_world_model.yaml $(WM_TUNE) --set train.total_steps=12000 --set train.stop_at=4750
	$(NWM) train world-model configs/embedded_world_model.yaml $(WM_TUNE) --set train.total_steps=9000
	$(NWM) train world-model configs/embedded_world_model.yaml $(WM_TUNE2) --set train.total_steps=9000 --set train.stop_at=1750
	$(NWM) train world-model configs/embedded_world_model.yaml $(WM_TUNE2) --set train.total_steps=6000
	$(NWM) train world-model configs/embedded_world_model.yaml $(WM_TUNE3) --set train.total_steps=6000 --set train.stop_at=750
	$(NWM) train world-model configs/embedded_world_model.yaml $(WM_TUNE3) --set train.total_steps=8000
	$(NWM) train decoder configs/embedded_decoder.yaml --set world_model=$(SHIPPED_WM)
	$(NWM) train policy configs/embedded_nomad.yaml
	$(NWM) ship embedded-ti --autoencoder $(SHIPPED_AE) --world-model $(SHIPPED_WM)
	$(NWM) eval --model embedded-ti --compile --precision auto --rollout-blocks 1 4 8 --out runs/eval-embedded-ti
	$(NWM) ship embedded-ti --autoencoder $(SHIPPED_AE) --world-model $(SHIPPED_WM) --eval runs/eval-embedded-ti/eval.json
	$(NWM) ship-policy nomad-tiny

# Your own data, proved on frames no one here drew (docs/your-data.md#a-world-no-one-here-wrote): a Bullet world
# in the official layout, the shipped models fine-tuned on it (about 1.5 h on a 2-core CPU; resumable), and
# `nwm eval` on its held-out maps against copy-last and the mean frame.
BULLET_DATA := --data data/bullet/datasets/bullet --splits data/bullet/data_splits/bullet --dataset bullet \
	--data-config data/bullet/config/data_config.yaml
data/bullet/config/data_config.yaml:
	$(PY) tools/bullet_world.py --out data/bullet

bullet: install data/bullet/config/data_config.yaml
	$(NWM) train autoencoder configs/bullet_autoencoder.yaml
	$(NWM) train world-model configs/bullet_world_model.yaml
	$(NWM) eval --checkpoint runs/bullet-wm/checkpoints/latest.pt $(BULLET_DATA) --official-sampler-n 0 \
		--n-rollouts 48 --out runs/eval-bullet

# Every user-facing workload on the fast path beside the official protocol (bench/results/suite.json).
bench: install
	$(PY) bench/bench_suite.py

clean:
	rm -rf $(VENV) .pytest_cache

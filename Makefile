# telegate-jax: common tasks. `make install` once, then any target.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# `make install EXTRAS=dev,cuda12` on an NVIDIA GPU machine (jax's CUDA 12 plugin)
EXTRAS ?= dev
export JAX_PLATFORMS ?= cpu

.PHONY: install system-deps test test-serial test-fast lint bench bench-teleop demo pipeline synth gpu-prep clean

install: system-deps
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[$(EXTRAS)]'
	@echo "installed into $(VENV); run 'make demo' or 'make test'"

# libosmesa6 renders offscreen without a GPU; installed when we may (root + apt).
system-deps:
	@if dpkg -s libosmesa6 >/dev/null 2>&1; then :; \
	elif command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	  apt-get install -y -q libosmesa6 >/dev/null 2>&1 || \
	  (apt-get update -q >/dev/null 2>&1 && apt-get install -y -q libosmesa6 >/dev/null 2>&1) || \
	  echo "warning: could not install libosmesa6; offscreen rendering will be skipped"; \
	else echo "note: install libosmesa6 (Debian/Ubuntu) for offscreen rendering"; fi

# Two processes: the pipeline tests (gate, evaluation, export, teleop) compile many
# programs of their own; one process for everything ran into the kernel's memory-map limit.
PIPELINE_TESTS := tests/test_gate.py tests/test_evaluate.py tests/test_render.py tests/test_export.py \
	tests/test_teleop.py

# The two run side by side: most of their time is single-threaded XLA compiles, so on two
# cores the wall time is about the longer one's (peak memory of both: ~13 GB). The pipeline
# tests' output follows the core tests'. `make test-serial` runs them one after the other.
test:
	@log=$$(mktemp); \
	$(BIN)/python -m pytest -q $(PIPELINE_TESTS) >$$log 2>&1 & pipeline=$$!; \
	trap 'kill $$pipeline 2>/dev/null; rm -f $$log; exit 130' INT TERM; \
	$(BIN)/python -m pytest -q $(foreach t,$(PIPELINE_TESTS),--ignore=$(t)); core=$$?; \
	echo "waiting for the pipeline tests (running since the start)..."; \
	wait $$pipeline; rc=$$?; cat $$log; rm -f $$log; \
	echo "core tests: exit $$core; pipeline tests: exit $$rc"; \
	if [ $$core -ne 0 ]; then exit $$core; fi; exit $$rc

test-serial:
	$(BIN)/python -m pytest -q $(foreach t,$(PIPELINE_TESTS),--ignore=$(t))
	$(BIN)/python -m pytest -q $(PIPELINE_TESTS)

test-fast:
	$(BIN)/python -m pytest -q -m "not slow"

lint:
	$(BIN)/ruff check src tests bench experiments

bench:
	$(BIN)/python -m telegate_jax.envs.bench --num-envs 8 32 --steps 20

# numpy-only deploy latency of a gated 4-expert policy (bench/deploy.md)
bench-teleop:
	$(BIN)/python bench/teleop_latency.py

# The main job on the embedded default: train the smoke expert on synthetic walking (CPU).
demo:
	rm -rf runs/demo
	$(BIN)/python -m telegate_jax.train --config experiments/smoke.py --run_dir runs/demo
	$(BIN)/python -m telegate_jax.plots learning-curve runs/demo --out runs/demo/learning_curve.png
	@echo "demo: checkpoint in runs/demo/checkpoints, logs runs/demo/metrics.csv and runs/demo/tb, curve runs/demo/learning_curve.png"

# The whole TeleGate pipeline, CPU-sized, on the synthetic library: 4 experts, the gate,
# evaluation, export, a numpy-only teleop replay (experiments/pipeline.py; resumable)
pipeline:
	$(BIN)/python experiments/pipeline.py --out runs/pipeline

# The synthetic library on its own: generate, check, picture.
synth:
	$(BIN)/python -m telegate_jax.motion synth --out runs/synth --minutes 6 --seed 0 --force
	$(BIN)/python -m telegate_jax.motion info runs/synth
	$(BIN)/python -m telegate_jax.motion contact-sheet runs/synth --out runs/synth/contact_sheet.png

# What a GPU machine without registry access needs (README, GPU machine): the wheels in .whl/
# and, where $TELEGATE_G1_MOVES points at the G1 Moves clips, its dance and karate clips
# (the dance_fight group) packed compactly in .gpu_data/dance_fight. Both are ignored by
# git, so a fresh checkout makes them again.
gpu-prep:
	bash bench/gpu.sh wheels
	@if [ -n "$$TELEGATE_G1_MOVES" ]; then \
	  $(BIN)/python bench/pack_motions.py "$$TELEGATE_G1_MOVES/csv" --fps 60 --group dance_fight --out .gpu_data/dance_fight; \
	else echo "TELEGATE_G1_MOVES not set: no .gpu_data/dance_fight (the synthetic library needs none)"; fi

clean:
	rm -rf runs/demo runs/synth runs/pipeline .pytest_cache

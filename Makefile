# s2r-lightning. `make train` and `make test` work on a fresh machine: they create .venv and
# install the project (torch pinned to 2.13.0, from pip's configured index or TORCH_INDEX) on first use.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

TASK ?= cup_catch
AGENT ?= s2r
SETTING ?= default
SEED ?= 1
STEPS ?=
RUN_DIR ?=
RESUME ?=
PRESET ?= none
ARGS ?=

TRAIN_ARGS := task=$(TASK) agent=$(AGENT) setting=$(SETTING) seed=$(SEED) preset=$(PRESET) \
	$(if $(STEPS),steps=$(STEPS)) $(if $(RUN_DIR),run_dir=$(RUN_DIR)) $(if $(RESUME),resume=$(RESUME)) $(ARGS)

.PHONY: results campaign export tune help install train eval report sweep test test-fast test-all lint bench-env bench-replay bench-update bench-state clean-venv

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-14s %s\n", $$1, $$2}'
	@echo "  train variables: TASK=$(TASK) AGENT=$(AGENT) SETTING=$(SETTING) SEED=$(SEED) STEPS= RUN_DIR= RESUME= PRESET=$(PRESET) ARGS="

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, pinned: a bare `torch` requirement would pull a multi-GB CUDA build.
	# TORCH_INDEX: an index to take it from (e.g. PyTorch's CPU wheel index); default: pip's own.
	$(PY) -m pip install --quiet $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

install: $(STAMP) ## create .venv and install the project (+ dev tools)

train: $(STAMP) ## train: make train TASK=cup_catch AGENT=s2r SETTING=default SEED=1 [STEPS= PRESET=smoke RESUME=last ARGS=...]
	$(PY) -m s2r_lightning.train $(TRAIN_ARGS)

TASKS ?= $(TASK)
AGENTS ?= $(AGENT)
SEEDS ?= 1-3
LAUNCHER ?= basic
# SEEDS: comma-separated seeds and ranges, SEEDS=1-5 or SEEDS=1,3-5,9 -> 1,2,3,4,5 / 1,3,4,5,9
# (duplicates dropped; printed as integers whatever the awk); anything else, a seed >= 2**32 or a
# range of more than 10000 seeds -> BAD, refused by the sweep recipe
SEED_SWEEP = $(shell awk -v s='$(SEEDS)' 'BEGIN { n = split(s, it, ","); bad = (n == 0); out = ""; \
	for (i = 1; i <= n; i++) { lo = it[i]; hi = it[i]; \
		if (it[i] ~ /^[0-9]+-[0-9]+$$/) { split(it[i], ab, "-"); lo = ab[1]; hi = ab[2] } \
		else if (it[i] !~ /^[0-9]+$$/) { bad = 1; break } \
		if (hi + 0 < lo + 0 || hi + 0 > 4294967295 || hi - lo > 9999) { bad = 1; break } \
		for (k = lo + 0; k <= hi + 0; k++) { v = sprintf("%.0f", k); if (!(v in seen)) { seen[v] = 1; out = out (out == "" ? "" : ",") v } } } \
	print (bad ? "BAD" : out) }')
# LAUNCHER=local runs every job at once on this machine: each sees GPUS GPUs (default: this
# machine's, from nvidia-smi; 0 without one) and uses the launcher's cpus_per_task threads.
# A CUDA_VISIBLE_DEVICES of the caller's is kept to: its GPUs are counted and handed on.
comma := ,
ifneq ($(filter environment command,$(origin CUDA_VISIBLE_DEVICES)),)
GPUS ?= $(words $(subst $(comma), ,$(CUDA_VISIBLE_DEVICES)))
VISIBLE_ENV = S2R_LOCAL_VISIBLE=$(CUDA_VISIBLE_DEVICES)
else
GPUS ?= $(shell nvidia-smi -L 2>/dev/null | grep -c '^GPU ')
endif
# jobs of the sweep (tasks x agents x seeds), for the LAUNCHER=local note on cores
SWEEP_SIZE = $(shell echo $$(( $(words $(subst $(comma), ,$(TASKS))) * $(words $(subst $(comma), ,$(AGENTS))) * $(words $(subst $(comma), ,$(SEED_SWEEP))) )))
LOCAL_ENV = $(if $(filter local,$(LAUNCHER)),S2R_LOCAL_GPUS=$(GPUS) $(VISIBLE_ENV))
LOCAL_ARGS = $(if $(filter local,$(LAUNCHER)),'trainer.threads=$${hydra:launcher.cpus_per_task}')
sweep: $(STAMP) ## one run per task x agent x seed: make sweep TASKS=cup_catch,walker_walk AGENTS=s2r,rad SEEDS=1-5 [LAUNCHER=local|slurm] [GPUS=] [STEPS=]
	@case "$(LAUNCHER)" in basic|local|slurm) ;; *) echo "error: LAUNCHER='$(LAUNCHER)' is invalid; allowed: basic (one job after the other), local (all at once on this machine), slurm" >&2; exit 2;; esac
	@if [ "$(SEED_SWEEP)" = BAD ]; then echo "error: SEEDS='$(SEEDS)' is invalid; allowed: seeds below 2**32 and ranges N-M (M >= N, at most 10000 seeds) separated by commas, e.g. 1-5 or 1,3-5,9" >&2; exit 2; fi
	@c=$$(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc); if [ "$(LAUNCHER)" = local ] && [ $(SWEEP_SIZE) -gt $$c ]; then echo "note: LAUNCHER=local starts all $(SWEEP_SIZE) jobs at once on $$c cores: each runs about $$(( ($(SWEEP_SIZE) + c - 1) / c ))x slower than alone; the default launcher runs them one after the other" >&2; fi
	$(LOCAL_ENV) $(PY) -m s2r_lightning.train -m task=$(TASKS) agent=$(AGENTS) "seed=$(SEED_SWEEP)" setting=$(SETTING) resume=auto \
		$(if $(filter-out basic,$(LAUNCHER)),hydra/launcher=$(LAUNCHER)) $(LOCAL_ARGS) $(if $(STEPS),steps=$(STEPS)) $(ARGS)

TRIALS ?= 20
TUNE_STEPS ?= 20000
tune: $(STAMP) ## Optuna search of S2R's critic lr and beta end on a short budget (conf/hydra/sweeper/tune.yaml): make tune TASK=cartpole_swingup [TRIALS=20 TUNE_STEPS=20000]
	@if ! [[ "$(TRIALS)" =~ ^[1-9][0-9]*$$ ]]; then echo "error: TRIALS='$(TRIALS)' is invalid; allowed: an integer >= 1 (the runs of the search)" >&2; exit 2; fi
	$(PY) -m s2r_lightning.train -m hydra/sweeper=tune hydra.sweeper.n_trials=$(TRIALS) \
		'+hydra.hydra_logging.loggers.alembic.level=WARNING' task=$(TASK) agent=$(AGENT) setting=$(SETTING) \
		seed=$(SEED) steps=$(TUNE_STEPS) resume=auto $(ARGS)

RUNS ?= runs
OUT ?=
report: $(STAMP) ## Table 1, curves and rliable aggregates from run dirs: make report RUNS=runs [OUT=report]
	$(PY) -m s2r_lightning.report "$(RUNS)" $(if $(OUT),--out "$(OUT)") $(ARGS)

results: $(STAMP) ## the learning tables and curves in docs/benchmarks.md and README, from the ledger benchmarks/results
	$(PY) -m s2r_lightning.report benchmarks/results --columns 20000 100000 --out docs/results --docs docs/benchmarks.md --summary README.md > /dev/null
	@echo "wrote docs/results/ and the results blocks of docs/benchmarks.md and README.md"

export: $(STAMP) ## a trained agent for acting (networks + config, no replay): make export CKPT=run_dir/checkpoints/last.ckpt OUT=policy.pt
	@test -n "$(CKPT)" -a -n "$(OUT)" || { echo "error: CKPT and OUT are required; allowed: make export CKPT=<run_dir>/checkpoints/last.ckpt OUT=policy.pt" >&2; exit 2; }
	$(PY) -m s2r_lightning.export "$(CKPT)" --out "$(OUT)" $(ARGS)

campaign: $(STAMP) ## the benchmark campaign: train benchmarks/campaign_plan.yaml's jobs into the ledger (resumable) [ARGS=--jobs 2 --commit]
	$(PY) benchmarks/campaign.py run $(ARGS)

EPISODES ?= 10
eval: $(STAMP) ## evaluate a checkpoint: make eval CKPT=run_dir/checkpoints/last.ckpt [EPISODES=10 SETTING=image VIDEO=1]
	@test -n "$(CKPT)" || { echo "error: CKPT is required; allowed: make eval CKPT=<run_dir>/checkpoints/last.ckpt" >&2; exit 2; }
	@case "$(VIDEO)" in ""|0|1|true|false|yes|no) ;; *) echo "error: VIDEO='$(VIDEO)' is invalid; allowed: 1, true or yes (an mp4), 0, false, no or unset (none)" >&2; exit 2;; esac
	$(PY) -m s2r_lightning.evaluate "$(CKPT)" --episodes $(EPISODES) $(if $(filter command line environment,$(origin SETTING)),--setting $(SETTING)) $(if $(filter 1 true yes,$(VIDEO)),--video) $(ARGS)

# Test processes (pytest-xdist): one per core this shell may use (nproc follows the CPU affinity);
# TEST_WORKERS=0 runs the tests in this process, one after another. Each worker gives torch
# cores // workers threads (tests/conftest.py), so the workers do not spin against each other.
TEST_WORKERS ?= $(shell nproc 2>/dev/null || echo 1)
PYTEST = $(PY) -m pytest -q -n $(TEST_WORKERS) $(if $(filter 0,$(TEST_WORKERS)),,--dist worksteal)

test: $(STAMP) ## the test suite without the slow tier (what CI runs) [TEST_WORKERS=<nproc>]
	$(PYTEST) -m "not slow"

test-fast: $(STAMP) ## unit tests only, no training runs (day-to-day; minutes)
	$(PYTEST) -m "not slow and not integration"

test-all: $(STAMP) ## every test: make test's plus the slow tier (full smoke runs of every agent and setting)
	$(PYTEST)

lint: $(STAMP) ## ruff
	$(PY) -m ruff check src callbacks tests benchmarks

bench-env: $(STAMP) ## env speed per setting vs raw render
	$(PY) benchmarks/env_speed.py $(ARGS)

bench-replay: $(STAMP) ## replay memory and sampling speed vs a naive buffer
	$(PY) benchmarks/replay.py $(ARGS)

bench-update: $(STAMP) ## ms per update per agent vs bare encoder fwd+bwd
	$(PY) benchmarks/update_speed.py $(ARGS)

bench-state: $(STAMP) ## State SAC, cartpole_swingup + cup_catch, 100k env steps, 3 seeds, learning curve
	$(PY) benchmarks/state_sac.py $(ARGS)


clean-venv: ## remove .venv
	rm -rf $(VENV)

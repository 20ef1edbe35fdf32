# Two commands do all the set-up on a fresh machine with Python 3.11+:
#   make demo   - baseline evaluation on the paper scenario (tables + figures in results/paper)
#   make test   - the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-dev

export SDL_VIDEODRIVER ?= dummy
export SDL_AUDIODRIVER ?= dummy
export MPLBACKEND ?= Agg

.PHONY: demo test bench train clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first, pinned: 2.13.0 is a CPU build; anything else may pull a multi-GB CUDA build
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e ".[dev,train]"
	touch $@

test: $(STAMP)
	$(BIN)/python -m pytest -q

# the shipped PPO model gets its own row beside the baselines (same seeds)
demo: $(STAMP)
	$(BIN)/python scripts/evaluate_baselines.py --scenario paper --ppo models/ppo_n3.zip --out results/paper --overwrite

bench: $(STAMP)
	$(BIN)/python -m pip install -q -e ".[bench]"
	$(BIN)/python scripts/benchmark.py --out results/benchmark.json --figure docs/decision_latency.png

# the shipped model's training run (about 22 min on 2 cores; see README)
train: $(STAMP)
	$(BIN)/python scripts/train_ppo.py --out runs/ppo-n3

clean:
	rm -rf $(VENV) results .pytest_cache

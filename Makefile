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

.PHONY: demo test test-floor test-rllib test-benchmarl venvs docs bench mutants train train-actor train-actor-rollout clean

# the oldest versions pyproject.toml declares, for `make test-floor`
FLOOR       := .venv-floor
FLOOR_STAMP := $(FLOOR)/.installed
FLOOR_PINS  := numpy==1.26.4 numba==0.60.0 gymnasium==1.0.0 pettingzoo==1.24.3 pymunk==7.0.0 \
               pygame==2.5.0 scipy==1.10.1 matplotlib==3.8.0 tqdm==4.60.0 pytest==8.0.0 hypothesis==6.100.0 \
               pytest-xdist==3.5.0

# a venv at $(1) with torch first, pinned (2.13.0 is a CPU build; anything else may pull a
# multi-GB CUDA build), then the package with the extras $(2)
define torch_venv
	$(PYTHON) -m venv $(1)
	$(1)/bin/python -m pip install -q --upgrade pip
	$(1)/bin/python -m pip install -q torch==2.13.0
	$(1)/bin/python -m pip install -q -e ".[$(2)]"
	touch $@
endef

DEV_EXTRAS := dev,train,torchrl,docs
$(STAMP): pyproject.toml
	$(call torch_venv,$(VENV),$(DEV_EXTRAS))

# the suite's tests spread over every core (pytest-xdist; worksteal: the slow ones vary from
# 5 s to 80 s); `pytest -q` alone runs them one after another
XDIST := -n auto --dist worksteal

test: $(STAMP)
	$(BIN)/python -m pytest -q $(XDIST)

$(FLOOR_STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(FLOOR)
	$(FLOOR)/bin/python -m pip install -q --upgrade pip
	$(FLOOR)/bin/python -m pip install -q $(FLOOR_PINS)
	$(FLOOR)/bin/python -m pip install -q --no-deps -e .
	touch $@

# the quick suite (PettingZoo's own tests included) on the declared floor versions
test-floor: $(FLOOR_STAMP)
	$(FLOOR)/bin/python -m pytest -q -m "not slow" -p no:cacheprovider $(XDIST)

# RLlib and BenchMARL each in its own venv, .venv-<extra> with the extras dev,<extra>: ray[rllib]
# installs gymnasium 1.2.2, BenchMARL pins torchrl < 0.12
RLLIB       := .venv-rllib
BENCHMARL   := .venv-benchmarl
RLLIB_STAMP := $(RLLIB)/.installed
BENCHMARL_STAMP := $(BENCHMARL)/.installed
comma := ,
.venv-%/.installed: pyproject.toml Makefile
	$(call torch_venv,.venv-$*,dev$(comma)$*)

# RLlib: training, resume, evaluation; the evaluation and the studies on a Ray head started by
# the tests (--ray-address)
test-rllib: $(RLLIB_STAMP)
	$(RLLIB)/bin/python -m pytest -q -p no:cacheprovider tests/test_rllib.py tests/test_ray_backend.py tests/test_pettingzoo_suite.py

# BenchMARL: the native TorchRL env and the BenchMARL task
test-benchmarl: $(BENCHMARL_STAMP)
	$(BENCHMARL)/bin/python -m pytest -q -p no:cacheprovider tests/test_libraries.py

# the three other suites' venvs (CI installs them while `make test` runs)
venvs: $(FLOOR_STAMP) $(RLLIB_STAMP) $(BENCHMARL_STAMP)

# the shipped PPO model and the shipped actor get their own rows beside the baselines (same seeds)
demo: $(STAMP)
	$(BIN)/python scripts/evaluate_baselines.py --scenario paper --ppo baselines/models/ppo_n3.zip --actor baselines/models/actor_n3.pt --actor baselines/models/actor_n3_rollout.pt --out results/paper --overwrite --batched

bench: $(STAMP)
	$(BIN)/python -m pip install -q -e ".[bench]"
	$(BIN)/python scripts/benchmark.py --out results/benchmark.json --figure docs/decision_latency.png --search-figure docs/search_latency.png --batched-figure docs/batched_throughput.png

# mutation testing: each listed one-line bug applied alone, its tests run (about 30 min; docs/mutants.md)
mutants: $(STAMP)
	$(BIN)/python scripts/mutants.py --report docs/mutants.md

# the documentation site from docs/ into site/ (links and anchors checked: --strict)
docs: $(STAMP)
	$(BIN)/python -m mkdocs build --strict  # not --quiet: it hides the warnings strict counts

# the shipped model's training run (15.3 min measured on 2 cores; docs/learned_policies.md)
train: $(STAMP)
	$(BIN)/python scripts/train_ppo.py --out runs/ppo-n3

# the shipped actor's recipe (docs/learned_policies.md): DAgger on the switching controller's
# decisions, then PPO fine-tuning (local critic); seed 2, the best validated of the three seeds (~8 min;
# its weights bit for bit on the kind of CPU it was trained on: docs/learned_policies.md)
train-actor: $(STAMP)
	$(BIN)/python scripts/train_imitation.py --seed 2 --out runs/actor-n3/imitation
	$(BIN)/python scripts/train_mappo.py --critic local --seed 2 --init runs/actor-n3/imitation/actor.pt --out runs/actor-n3/ppo

# the rollout-teacher actor (baselines/models/actor_n3_rollout.pt): DAgger on the rollout planner's
# labels, seed 1; its round 4 is the shipped file (weights bit for bit, checked; ~30-50 min)
train-actor-rollout: $(STAMP)
	$(BIN)/python scripts/train_imitation.py --seed 1 --out runs/actor-n3-rollout \
	    --teacher "rollout(horizon=10,candidates=deviations,formation_weight=50)"

clean:
	rm -rf $(VENV) $(FLOOR) $(RLLIB) $(BENCHMARL) results site .pytest_cache

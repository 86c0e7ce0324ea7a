# The two commands of the README: `make demo` (train PPO on CartPole, print a summary, write the
# curve) and `make test` (the fast test suite). Both build .venv first: the demo needs only the core
# install, the tests the `dev` extra (every optional dependency the suite exercises).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
comma := ,
EXTRAS ?= dev
STAMP := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))
CORE := $(VENV)/.installed-core

.PHONY: venv demo test test-slow docs bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# torch first, pinned to the CPU build on disk when torch is absent; any other spec would pull a CUDA build.
$(CORE): $(BIN)/python pyproject.toml
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e .
	touch $(CORE)

$(STAMP): $(CORE)
	$(BIN)/pip install -q -e ".[$(EXTRAS)]"
	touch $(STAMP)

venv: $(STAMP)

demo: $(CORE)
	$(BIN)/reciperl train ppo --env CartPole-v1 --steps 100000 --name demo --set lr.lr=1e-3 --set train.eval_every=7

# one pytest worker per core (each test process keeps torch at the recipe's thread count)
test: venv
	$(BIN)/python -m pytest -n auto

test-slow: venv
	$(BIN)/python -m pytest -n auto -m slow

# the documentation site (mkdocs-material + mkdocstrings); --strict turns every warning into an error
docs: venv
	$(BIN)/pip install -q -e ".[docs]"
	$(BIN)/mkdocs build --strict --site-dir build/site

bench: venv
	$(BIN)/pip install -q -e ".[bench,mujoco]"
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) runs

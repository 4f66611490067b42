# dbql — all set-up in two commands: `make run` (install + main job) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
# Benchmark models: CI and tests point the model search path at ../shared/models.
export DBQL_MODEL_PATH ?= $(CURDIR)/../shared/models

.PHONY: install run test lint format docs bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

install: $(BIN)/python
	# The CPU build of PyTorch first: a bare `torch` requirement can pull a CUDA build of GBs.
	# Byte-compiled at install (pip's default): with PYTHONDONTWRITEBYTECODE set, as on these
	# machines, `--no-compile` made every test process compile torch and numba anew.
	$(BIN)/pip install --quiet torch==2.13.0
	# The cluster launchers' extras too, so that CI tests submitit and Ray (tests/test_launchers.py),
	# MLflow (tests/test_logger.py starts an mlflow server) and the docs site (make docs).
	$(BIN)/pip install --quiet -e '.[test,slurm,ray,mlflow,docs]'
	# Benchmark models: downloaded where the network allows (found on DBQL_MODEL_PATH otherwise).
	-$(BIN)/dbql models fetch || echo "dbql: could not download every benchmark model; using DBQL_MODEL_PATH=$(DBQL_MODEL_PATH)"

# The main job: 5,000 episodes of 3-step DBQL_DP on Racetrack (< 1 min; 10 checkpoints).
run: install
	$(BIN)/dbql run agent=dbql_dp n=3 env=racetrack train.episodes=5000

# The ten slowest tests are listed at the end (issue 19 tracks the suite's time).
test: install
	$(BIN)/python -m pytest -n 2 --dist loadgroup --durations=10 tests

# Style, and the layers of dbql_cli (import-linter: the contracts in pyproject.toml).
lint:
	$(BIN)/ruff check dbql_cli tests bench docs/hooks
	$(BIN)/ruff format --check dbql_cli tests bench docs/hooks
	$(BIN)/lint-imports --no-cache --no-logo

format:
	$(BIN)/ruff format dbql_cli tests bench docs/hooks
	$(BIN)/ruff check --fix dbql_cli tests bench docs/hooks

# The documentation site (mkdocs.yml) into site/; --strict: a broken link or a missing page fails.
docs:
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

bench: install
	$(BIN)/python -m bench.run

clean:
	rm -rf $(VENV) .pytest_cache site

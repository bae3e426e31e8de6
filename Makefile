# Two commands for a new user: `make quickstart` and `make test`. Both create the virtual environment on first use.
PYTHON ?= python3
VENV ?= .venv
VENV_LATEST ?= .venv-latest
PYTEST_WORKERS ?= 2

.PHONY: install quickstart test test-latest lint format bench-speed bench-smoke bench report clean

# What the quickstart needs (the package, Box2D, matplotlib), then everything else for the tests and tools.
$(VENV)/.installed-core: setup.cfg setup.py constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q -c constraints.txt torch==2.13.0
	$(VENV)/bin/pip install -q -c constraints.txt -e ".[box2d,plots]"
	touch $@

$(VENV)/.installed: $(VENV)/.installed-core
	$(VENV)/bin/pip install -q -c constraints.txt -e ".[demos,box2d,zoo,plots,bench,ray,crafter,tests,dev]"
	touch $@

# The core (everything but what needs imitation) on the newest stable-baselines3 and gymnasium 1.x, without imitation,
# with Minari (which needs numpy >= 2, so it is not on the default stack).
$(VENV_LATEST)/.installed: setup.cfg setup.py
	$(PYTHON) -m venv $(VENV_LATEST)
	$(VENV_LATEST)/bin/pip install -q --upgrade pip
	$(VENV_LATEST)/bin/pip install -q torch==2.13.0
	$(VENV_LATEST)/bin/pip install -q --upgrade "stable-baselines3>=2.7" "gymnasium>=1.0"
	$(VENV_LATEST)/bin/pip install -q -e ".[tests,box2d,minari]"
	touch $@

install: $(VENV)/.installed

quickstart: $(VENV)/.installed-core
	$(VENV)/bin/python examples/quickstart.py

test: $(VENV)/.installed
	$(VENV)/bin/pytest -n $(PYTEST_WORKERS) tests

test-latest: $(VENV_LATEST)/.installed
	$(VENV_LATEST)/bin/python -c "import stable_baselines3, gymnasium; print('stable-baselines3', stable_baselines3.__version__, 'gymnasium', gymnasium.__version__)"
	$(VENV_LATEST)/bin/pytest -n $(PYTEST_WORKERS) -m "not imitation" tests

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check sb3_forger tests benchmarks examples
	$(VENV)/bin/black --check sb3_forger tests benchmarks examples
	$(VENV)/bin/mypy sb3_forger

format: $(VENV)/.installed
	$(VENV)/bin/ruff check --fix sb3_forger tests benchmarks examples
	$(VENV)/bin/black sb3_forger tests benchmarks examples

bench-speed: $(VENV)/.installed
	$(VENV)/bin/python benchmarks/speed.py

# the benchmark grid resumes where it stopped: run it again to continue; SEEDS=N runs seeds 0..N-1
SEEDS ?= 5
WORKERS ?= 2
bench-smoke: $(VENV)/.installed
	$(VENV)/bin/python benchmarks/run.py --smoke --workers $(WORKERS) --results benchmarks/results/smoke

bench: $(VENV)/.installed
	$(VENV)/bin/python benchmarks/run.py --grid paper --n-seeds $(SEEDS) --workers $(WORKERS)

report: $(VENV)/.installed
	$(VENV)/bin/python benchmarks/report.py --results benchmarks/results/paper --out benchmarks

clean:
	rm -rf $(VENV) $(VENV_LATEST) build *.egg-info .pytest_cache quickstart_out

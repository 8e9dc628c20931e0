# Two commands for a newcomer: `make demo` and `make test`. Both set themselves up.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup test demo bench results lint clean

# (Re)install when the venv is missing or older than pyproject.toml.  pip's byte-compile
# of every installed module was 40 of its 70 s here; deploy/bytecode.py compiles only what
# cloudwing and its suite import (12 s), even where PYTHONDONTWRITEBYTECODE is set.
$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "cloudwing needs Python >= 3.11 (found " + sys.version.split()[0] + ")")'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check --upgrade pip
	$(PY) -m pip install -q --disable-pip-version-check --no-compile -e '.[test]'
	$(PY) -m cloudwing.deploy.bytecode
	@touch $(STAMP)

setup: $(STAMP)

# Three workers on two cores (WORKERS=0: in one process): much of the suite's time is
# real-time flights and node start-ups waiting on the clock, not on the CPU; a third worker
# fills those waits (the real-time tests' nodes run at a higher priority: tests/conftest.py);
# worksteal: a worker that runs out takes tests from the end of a busy one's share;
# --durations: the slowest tests of the run, where the suite's time goes.
# common/kernels.py keeps numba's cache in step with the kernels' sources.
WORKERS ?= 3

# The numba kernels compile once here, not in every node of the first tests at once.
test: $(STAMP)
	$(VENV)/bin/cloudwing warm
	$(PY) -m pytest -q --durations=15 -n $(WORKERS) $(if $(filter 0,$(WORKERS)),,--dist worksteal)

demo: $(STAMP)
	$(VENV)/bin/cloudwing demo

bench: $(STAMP)
	$(PY) -m bench

results: $(STAMP)
	$(VENV)/bin/cloudwing campaign all

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .cache
	rm -rf $${XDG_CACHE_HOME:-$$HOME/.cache}/cloudwing/numba

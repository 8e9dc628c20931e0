# Two commands for a newcomer: `make demo` and `make test`. Both set themselves up.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup test demo bench results lint clean

# (Re)install when the venv is missing or older than pyproject.toml.
$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "cloudwing needs Python >= 3.11 (found " + sys.version.split()[0] + ")")'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check --upgrade pip
	$(PY) -m pip install -q --disable-pip-version-check -e '.[test]'
	@touch $(STAMP)

setup: $(STAMP)

# numba's on-disk cache is keyed on a function's own file, not on the kernels it calls
# (cloud._correct_axes holds kfln._correct, which holds smallmat's): the suite compiles
# into a cache named after every kernel source, so an edit of one cannot leave another
# stale.  Older caches are removed.
KERNELS   := $(shell grep -l '@njit' common/*.py cloud_node/*.py uav_node/*.py netem/*.py 2>/dev/null)
NUMBA_DIR := .cache/numba/$(shell cat $(KERNELS) | sha1sum | cut -c1-12)

test: $(STAMP)
	@mkdir -p $(NUMBA_DIR)
	@find .cache/numba -mindepth 1 -maxdepth 1 ! -path '$(NUMBA_DIR)' -exec rm -rf {} +
	NUMBA_CACHE_DIR=$(CURDIR)/$(NUMBA_DIR) $(PY) -m pytest -q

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

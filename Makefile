# Two entry points for a fresh machine: `make demo` (the main job on the built-in default) and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# torch 2.14.1 + torchvision 0.29.1 are the pinned pair that installs from this workplace's disk; override
# TORCH_SPEC for another platform, e.g. `make test TORCH_SPEC="torch torchvision"`.
TORCH_SPEC ?= torch==2.14.1 torchvision==0.29.1

.PHONY: install demo test browser mutation bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q $(TORCH_SPEC)
	$(VENV)/bin/pip install -q -e '.[test,onnx,nuscenes,ros]'
	$(VENV)/bin/pip install -q --no-deps 'nuscenes-devkit>=1.1'   # see pyproject: it pins numpy<2 needlessly
	touch $@

install: $(VENV)/.installed

demo: $(VENV)/.installed
	$(VENV)/bin/robustcalib demo --out demo_out

test: $(VENV)/.installed browser
	$(PY) -m pytest

# headless Chromium + chromedriver from the distribution's packages, for the report's browser test
# (tests/test_report.py); skipped when already there. Needs root or sudo on a Debian/Ubuntu machine.
browser:
	@if [ ! -x /usr/bin/chromium ] || [ ! -e /usr/bin/chromedriver ]; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  ( $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium chromium-driver ) \
	    || echo "warning: chromium could not be installed; the report's browser test skips (fails where CI is set)"; \
	fi

# mutation testing of geometry/, losses/, metrics and aggregate (time-boxed; writes benchmarks/results/mutation.*)
mutation: $(VENV)/.installed
	$(VENV)/bin/pip install -q -e '.[mutation]'
	$(PY) benchmarks/mutation_test.py --max-minutes 20

clean:
	rm -rf $(VENV) demo_out

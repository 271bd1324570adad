# Each target sets itself up into a local virtualenv (.venv) first.
# torch==2.13.0 is installed before the project: on these machines it is a CPU build on
# local disk, and the project's own torch requirement is a range that 2.13.0 satisfies.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell sha1sum pyproject.toml | cut -c1-12)

# Headless Chromium for the viewer's browser test (tests/viewer/test_browser.py), from Debian.
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

# The pose estimator (`forecaster estimate`) runs in its own virtualenv: MediaPipe's pins
# (numpy<2, protobuf<5, non-headless OpenCV) must not touch the core environment.
EST_VENV  := .venv-estimator
EST_STAMP := $(EST_VENV)/.installed-$(shell sha1sum requirements-estimator.txt | cut -c1-12)

.PHONY: setup test run evaluate lint clean browser estimator

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

browser:
	@command -v chromium >/dev/null && command -v chromedriver >/dev/null || { \
	  $(SUDO) apt-get update -qq && \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver; }

estimator: $(EST_STAMP)

$(EST_STAMP): requirements-estimator.txt
	test -x $(EST_VENV)/bin/python || python3 -m venv $(EST_VENV)
	$(EST_VENV)/bin/python -m pip install -q --upgrade pip
	$(EST_VENV)/bin/python -m pip install -q -r requirements-estimator.txt
	rm -f $(EST_VENV)/.installed-*
	touch $(EST_STAMP)

test: lint browser estimator
	$(PY) -m pytest -q

run: $(STAMP)
	$(VENV)/bin/forecaster demo

evaluate: $(STAMP)
	$(VENV)/bin/forecaster evaluate --protocol srnn8 --predictor model --checkpoint benchmark
	$(VENV)/bin/forecaster evaluate --protocol dense256 --predictor model --checkpoint default

clean:
	rm -rf $(VENV) $(EST_VENV) .pytest_cache .ruff_cache

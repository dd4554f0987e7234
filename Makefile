# Set up a virtual environment with everything shunjun_drake needs, then run
# the demo or the tests. `make demo` and `make test` are the README's commands.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Debian packages: Graphviz (the system diagram), espeak-ng and alsa-utils (the spoken calls).
APT := graphviz espeak-ng alsa-utils

.PHONY: setup demo test lint test-slow bench diagram clean

$(STAMP): pyproject.toml
	@{ command -v dot && command -v espeak-ng && command -v aplay; } >/dev/null 2>&1 || \
	  { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get install -y -qq $(APT) >/dev/null 2>&1 || (apt-get update -qq >/dev/null 2>&1 && \
	   apt-get install -y -qq $(APT) >/dev/null 2>&1)) || \
	  echo "note: not installed: $(APT) ('shunjun diagram' needs Graphviz, the spoken calls espeak-ng and aplay)"; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[test]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/shunjun demo $(ARGS)

test: $(STAMP) lint
	$(BIN)/python -m pytest -q $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow $(ARGS)

bench: $(STAMP)
	@for b in benchmarks/*.py; do echo "== $$b"; $(BIN)/python $$b | tail -1; done

diagram: $(STAMP)
	$(BIN)/shunjun diagram --scenario diagrams/sim.yaml --force

clean:
	rm -rf $(VENV) build *.egg-info

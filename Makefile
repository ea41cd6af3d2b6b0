# lbdnn — the two commands a fresh machine needs.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -qq -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

## make demo: reproduce the paper's two-link comparison (Table I + Figure 1) into results/two-link
demo: $(STAMP)
	$(BIN)/lbdnn run two-link --out results/two-link

## make test: the whole test suite (slow experiment tests included)
test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/lbdnn bench

clean:
	rm -rf $(VENV) results

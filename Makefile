# lbdnn — the two commands a fresh machine needs.
# The first supported interpreter on PATH (pyproject: requires-python >=3.11,<3.14); PYTHON=... overrides.
SUPPORTED := python3.11 python3.12 python3.13
PYTHON ?= $(firstword $(foreach p,$(SUPPORTED),$(shell command -v $(p) 2>/dev/null)))
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install bench clean

$(BIN)/python:
	@if [ -z "$(PYTHON)" ]; then \
	  echo "make: no supported Python found: lbdnn needs Python 3.11, 3.12 or 3.13 (none of $(SUPPORTED) is on PATH);" \
	       "install one, or name it: make PYTHON=/path/to/python3.12 ..." >&2; exit 1; fi
	$(PYTHON) -m venv $(VENV)

# uv installs the same pinned ranges as pip in a fraction of the time (15 s against 2 min here); pip is the
# fallback where uv cannot be had.  Both byte-compile what they install, and lbdnn's own sources are compiled
# after: where PYTHONDONTWRITEBYTECODE is set (as on this project's machines) Python never writes a .pyc
# itself, and every process would compile numpy, numba, scipy and lbdnn from source again — 2.5 s instead of
# 0.85 s for an `lbdnn` command that stops at a bad setting (the hostile-input tests alone start 96 of them).
UV_RANGE := uv>=0.5,<1

$(STAMP): $(BIN)/python pyproject.toml
	( $(BIN)/pip install -qq --no-compile '$(UV_RANGE)' && \
	  $(BIN)/uv pip install -q --compile-bytecode --python $(BIN)/python -e '.[test]' ) || \
	  $(BIN)/pip install -qq -e '.[test]'
	$(BIN)/python -m compileall -q src >/dev/null
	touch $(STAMP)

install: $(STAMP)

## make demo: reproduce the paper's two-link comparison (Table I + Figure 1) into results/two-link
demo: $(STAMP)
	$(BIN)/lbdnn run two-link --out results/two-link

## make test: the whole test suite (slow experiment tests included), one worker per core, a file per worker
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile

bench: $(STAMP)
	$(BIN)/lbdnn bench

clean:
	rm -rf $(VENV) results

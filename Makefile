# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
# PYTHON: a Python 3.11 (pybullet has wheels up to 3.11 only). TORCH_INDEX_URL: where the CPU
# build of torch comes from (see scripts/setup-venv.sh; README "Two commands").
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench lint venv clean

$(STAMP): pyproject.toml constraints.txt
	@PYTHON="$(PYTHON)" bash scripts/setup-system.sh
	@PYTHON="$(PYTHON)" VENV="$(VENV)" bash scripts/setup-venv.sh
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/rmfcli demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/rmfcli bench --out docs/benchmarks.json --markdown docs/benchmarks.md

# The code's standards (STYLE.md, habit 7); `.ci/run` runs this before the tests.
lint: $(STAMP)
	$(BIN)/ruff check rmfcli tests scripts
	$(BIN)/ruff format --check rmfcli tests scripts
	$(BIN)/mypy

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

# Quick start: `make demo` flies the paper mission, `make test` runs the tests.
# Both create .venv with what they need on first use (Python ≥ 3.11 and pip only).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
OUT    ?= out

.PHONY: demo test lint bench compare clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python -m pip install --quiet --no-deps 'mavproxy>=1.8'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/companion mission run configs/missions/paper.toml --out $(OUT)/paper --plots $(OUT)/paper/plots

compare: $(STAMP)
	$(BIN)/companion mission compare configs/missions/paper.toml

test: $(STAMP) lint
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check companion sim_bridge tests bench

bench: $(STAMP)
	@mkdir -p $(OUT)
	$(BIN)/python bench/bench_core.py --json $(OUT)/bench.json
	$(BIN)/python bench/bench_link.py --json $(OUT)/bench-link.json
	$(BIN)/python bench/bench_replay.py --json $(OUT)/bench-replay.json

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache

# Quick start: `make demo` flies the paper mission, `make test` runs the tests.
# Both create .venv with what they need on first use (Python ≥ 3.11 and pip only).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
BENCH_STAMP := $(VENV)/.bench-stamp
OUT    ?= out

.PHONY: demo test test-all test-slow lint bench compare clean build browser sitl

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,fast]'
	$(BIN)/python -m pip install --quiet --no-deps 'mavproxy>=1.8'
	@touch $(STAMP)

# The compiled fast path (quadmodel/fastpath.py): the math modules compiled by mypyc from
# their own source; rebuilt only when a source changed. Without a C compiler the
# interpreted modules run (slower, same results).
build: $(STAMP)
	@APF_PURE=1 $(BIN)/python -c 'import sys, quadmodel.fastpath as f; sys.exit(f.main(sys.argv[1:]))' build --if-stale --quiet || echo "fast path not built: running interpreted"

# ends with what the FTC and the height factor each buy: the realistic paper mission flown
# by every variant, one line each (improved passes; no-ftc crashes, traditional and
# literal-height stay behind the trap: the criteria each fails, on the truth)
demo: $(STAMP) build
	$(BIN)/companion mission run configs/missions/paper.toml --out $(OUT)/paper --plots $(OUT)/paper/plots
	$(BIN)/companion mission compare configs/missions/paper-realistic.toml --in-process --quiet --summary \
		--json $(OUT)/paper-realistic-compare.json

compare: $(STAMP)
	$(BIN)/companion mission compare configs/missions/paper.toml

# the report test's headless browser (Debian's chromium), installed where it is missing
browser:
	@scripts/ensure-chromium

# `make test` (≤ 4 min on 2 cores): the suite on 2 pytest-xdist workers (tests that share a
# module's fixture stay on one worker), then the tests that time themselves against the wall
# clock (marker realtime) alone. Long scenarios (marker slow) run in `make test-slow`; `make test-all`
# runs everything in one process, the codec properties over every message class included.
PYTEST_WORKERS ?= 2
test: $(STAMP) build lint browser
	$(BIN)/python -m pytest --ignore=tests/sitl -m "not slow and not realtime" -n $(PYTEST_WORKERS) --dist loadgroup
	$(BIN)/python -m pytest --ignore=tests/sitl -m "realtime and not slow"

test-all: $(STAMP) $(BENCH_STAMP) build lint browser
	APF_CODEC_ALL=1 $(BIN)/python -m pytest --ignore=tests/sitl

# against the real autopilots: PX4 SITL from $$PX4_SITL_DIR or ../shared/sitl/px4, ArduCopter SITL from
# $$ARDUPILOT_SITL_DIR or ../shared/sitl/ardupilot
sitl: $(STAMP) build
	$(BIN)/python -m pytest tests/sitl -v

# the long scenarios (marker slow: a 600 s mission, the batch-vs-single and batch campaign runs, the
# UDP spoof pair, a replayed session; ≈ 4 min),
# run by CI after `make sitl`
# the bench extra too: tests/project/test_bench.py runs the rotorpy comparison's code once (--quick)
test-slow: $(STAMP) $(BENCH_STAMP) build
	$(BIN)/python -m pytest --ignore=tests/sitl -m slow -v

lint: $(STAMP)
	$(BIN)/ruff check quadmodel mavio companion sim_bridge tests bench

# the bench extra (rotorpy, the simulator compared against) on top of the test install
$(BENCH_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	@touch $(BENCH_STAMP)

# one table of every figure (bench/bench_all.py); the scripts it draws on also run alone
bench: $(STAMP) build $(BENCH_STAMP)
	@mkdir -p $(OUT)
	$(BIN)/python bench/bench_all.py --json $(OUT)/bench.json

clean:
	-$(BIN)/python -c 'import quadmodel.fastpath as f; f.clean()'
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache .mypy_cache build

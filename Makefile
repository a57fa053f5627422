# hybridd: set-up, demo, tests. Each target creates .venv from nothing if needed.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean venv

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) (set PYTHON=...)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	@echo "compiling the estimator's kernels (numba, once, 20-45 s)"
	$(BIN)/python -c 'from hybridd.fusion.kernels import warm_up; warm_up()'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/hybridd demo $(DEMO_ARGS)

# Two passes: the tests that do not run in real time on both cores at once, then the
# real-time end-to-end ones (marker e2e) alone, since emulator, daemon and subscriber
# need both cores. Exit status 5 is "no test selected": fine for one pass (a PYTEST_ARGS
# that picks one file), not for both.
test: $(STAMP)
	$(BIN)/ruff check hybridd tests bench
	@none=0; \
	$(BIN)/python -m pytest -q -m 'not e2e' -n 2 $(PYTEST_ARGS) || { rc=$$?; [ $$rc -eq 5 ] || exit $$rc; none=1; }; \
	$(BIN)/python -m pytest -q -m e2e $(PYTEST_ARGS) || { rc=$$?; [ $$rc -eq 5 ] || exit $$rc; [ $$none -eq 0 ] || { echo "no test selected"; exit 5; }; }

lint: $(STAMP)
	$(BIN)/ruff check hybridd tests bench

bench: $(STAMP)
	$(BIN)/python bench/decode.py
	$(BIN)/python bench/latency.py
	$(BIN)/python bench/load.py --objects 5 --seconds 10

clean:
	rm -rf $(VENV) build *.egg-info

# Two commands on a fresh machine with only Python and pip:
#   make reproduce   set up .venv, install dcbrl, run the paper's experiment (results/paper)
#   make test        set up .venv, install dcbrl with the dev, ray, mpe and lbforaging extras
#                    (the adapter tests run on mpe2 and lbforaging), run the tests
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
ARGS ?=

.PHONY: reproduce test test-stock lint bench clean

$(BIN)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e .
	touch $@

$(BIN)/.installed-dev: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev,ray,mpe,lbforaging]"
	# marl-eval, to test `dcbrl export --format marl-eval` with the library that reads it: its
	# data utilities need only NumPy and colorama, while its pins (pandas 1.4.4) do not build
	# on this Python, hence without its dependencies
	$(BIN)/python -m pip install -q --no-deps "id-marl-eval==0.0.4" "colorama>=0.4"
	touch $(BIN)/.installed $@

reproduce: $(BIN)/.installed
	$(BIN)/dcbrl reproduce $(ARGS)

test: $(BIN)/.installed-dev
	$(BIN)/python -m pytest -n auto -q $(ARGS)

# The golden records, the plain-Python check and the real kernels' allocation balance again under
# numba's own pipeline (DCBRL_JIT=stock: none of dcbrl._jit.passes), with numba's bounds checks on
# (an index out of range raises instead of writing past an array; both kept apart in the cache):
# the three kernels they need compiled at once first (three processes on two cores: no helper
# process each for their callees, DCBRL_COMPILE_ASIDE=0)
STOCK := DCBRL_JIT=stock NUMBA_BOUNDSCHECK=1 DCBRL_TEST_NO_PRECOMPILE=1 DCBRL_COMPILE_ASIDE=0
test-stock: $(BIN)/.installed-dev
	$(STOCK) $(BIN)/dcbrl warmup --scenario paper --algorithms dcbrl & \
	$(STOCK) $(BIN)/dcbrl warmup --scenario rover-crater --algorithms dcbrl & \
	$(STOCK) $(BIN)/dcbrl warmup --scenario paper --algorithms ma-hql --dtype float32; wait
	$(STOCK) $(BIN)/python -m pytest -n auto -q tests/experiments/test_golden.py \
		tests/experiments/test_kernel_memory.py tests/test_jit.py \
		-k "golden or plain_python or frees" $(ARGS)

lint: $(BIN)/.installed-dev
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy

bench: $(BIN)/.installed
	$(BIN)/python benchmarks/throughput.py $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache

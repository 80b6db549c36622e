# The README's two commands: `make app` and `make test`.
PYTHON ?= python3
PORT ?= 8866

.PHONY: app test check install install-test lint format data benchmark results binder-test

install:
	$(PYTHON) -m pip install -q -e .

app: install
	@$(PYTHON) -c "from avpviz.ui.vega import enable_offline; enable_offline()"  # cache the Vega bundle
	$(PYTHON) -m avpviz.cli app --port $(PORT) --no-browser

install-test:
	$(PYTHON) -m pip install -q -e ".[test]"
	@sh scripts/install-browser.sh

# The whole suite on both cores (pytest-xdist; each test file stays on one worker, so the
# servers and fitted results a module shares are made once; the costliest files start
# first, tests/conftest.py, so that none runs alone at the end). Wall-clock bounds are
# benchmarks (benchmarks/bench_notice.py), run alone. The 15 slowest tests are listed.
TEST_WORKERS ?= 2
test: install-test
	$(PYTHON) -m ruff check avpviz tests benchmarks
	$(PYTHON) -m ruff format --check avpviz tests benchmarks
	$(PYTHON) -m mypy  # avpviz/, lenient settings in pyproject.toml
	$(PYTHON) -c "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"
	$(PYTHON) -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=15

# The edit loop (under a minute): lint, format, types, layers, and the fast tier (no
# browser, no server, no spawned worker: tests marked neither slow nor browser).
check:
	$(PYTHON) -m ruff check avpviz tests benchmarks
	$(PYTHON) -m ruff format --check avpviz tests benchmarks
	$(PYTHON) -m mypy
	$(PYTHON) -c "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"
	$(PYTHON) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder -m "not slow and not browser"

binder-test:  # builds the Binder environment in a clean venv (minutes, needs the package index)
	AVPVIZ_BINDER_TEST=1 $(PYTHON) -m pytest tests/test_binder.py

lint:
	$(PYTHON) -m ruff check avpviz tests benchmarks
	$(PYTHON) -m mypy

format:
	$(PYTHON) -m ruff format avpviz tests benchmarks
	$(PYTHON) -m ruff check --fix avpviz tests benchmarks

data:
	$(PYTHON) -m avpviz.cli simulate --out data

benchmark:
	$(PYTHON) benchmarks/bench_evaluate.py

# Shipped results for the bundled data and data/results/REPORT.md, recomputed from scratch
# (every scheme x paper/physics features x 10 models; about 4-5 min on 2 cores).
results:
	$(PYTHON) -m avpviz.reproduce --ship --no-cache

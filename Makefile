# gcmvs — the two commands a newcomer needs are `make demo` and `make test`; both install what they need.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install demo test test-isa lint bench gpu-check experiments-tiny clean help

help:  ## list the targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | sed 's/:.*##/\t/'

install: $(STAMP)  ## create .venv and install gcmvs (editable, with dev extras)

$(STAMP): pyproject.toml scripts/check_system_deps.sh
	@bash scripts/check_system_deps.sh
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

demo: install  ## generate the synthetic demo datasets and a preview figure
	$(PY) -m gcmvs.demo

# two workers (one torch thread each, see tests/conftest.py), a test file per worker at a time: the
# module-scoped fixtures (datasets, command runs) are built once
TEST_WORKERS ?= 2
test: install  ## run the whole test suite (TEST_WORKERS=2 processes)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

ISA ?=
test-isa: install  ## the float_sensitive tests under each CPU ISA here (default, avx2, avx512); or ISA="default"
	@bash scripts/test_isa.sh $(PY) $(ISA)

LINTED := src tests benchmarks experiments scripts
lint: install  ## ruff: lint rules and the formatting (`ruff format` fixes the latter)
	$(PY) -m ruff check $(LINTED)
	$(PY) -m ruff format --check $(LINTED)

bench: install  ## run the CPU benchmarks (numbers go in the closing notes, not in tests)
	$(PY) -m benchmarks

REFERENCE ?=
gpu-check: install  ## on a CUDA machine: CUDA tests + GPU benchmarks -> outputs/gpu_check.json; REFERENCE=GC-MVSNet checkout
	$(PY) -m benchmarks.gpu_check $(if $(REFERENCE),--reference $(REFERENCE))

TABLES := table1 table2 tnt table3 table4 table5 table6 dir
experiments-tiny: install  ## every paper table's tiny synthetic variant: outputs/experiments/tiny/<table>.{csv,md}
	@failed=""; for t in $(TABLES); do \
	  $(PY) -m gcmvs.experiments run $$t --tiny --dir outputs/experiments/tiny/$$t \
	    --out outputs/experiments/tiny || failed="$$failed $$t"; \
	done; \
	if [ -n "$$failed" ]; then echo "experiments-tiny: jobs failed in:$$failed (see the tables)"; exit 1; fi

clean:  ## remove generated caches and outputs (keeps .venv)
	rm -rf cache outputs logs multirun .pytest_cache

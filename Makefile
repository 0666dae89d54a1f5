# Two entry points: `make train` and `make test`. Each creates .venv if missing and installs the
# CPU build of torch 2.13.0 before the package (a looser torch requirement pulls a multi-GB CUDA
# build). GPU users: TORCH_INDEX=https://download.pytorch.org/whl/cu126 make train
VENV ?= .venv
PY := $(VENV)/bin/python
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu
PYTEST_ARGS ?=
TRAIN_ARGS ?=

.PHONY: install train test lint clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip show torch >/dev/null 2>&1 || $(PY) -m pip install -q --retries 1 torch==2.13.0 --index-url $(TORCH_INDEX)
	$(PY) -m pip install -q -e '.[test,lint]'
	touch $@

install: $(VENV)/.installed

train: install
	MPLBACKEND=Agg $(VENV)/bin/dclpp-dist train $(TRAIN_ARGS)

# pytest exits 5 when it collected no test: that must fail, not pass silently.
test: install
	MPLBACKEND=Agg $(PY) -m pytest $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "error: pytest collected no tests" >&2; exit 1; fi; exit $$rc

# Style and types: ruff (pyproject.toml [tool.ruff]) and mypy against a baseline that may only
# shrink (launch/lint/mypy_baseline.py). .ci/run calls it before the tests.
LINT_PATHS := dclpp_dist tests launch
lint: install
	$(VENV)/bin/ruff check $(LINT_PATHS)
	$(VENV)/bin/ruff format --check $(LINT_PATHS)
	$(PY) launch/lint/mypy_baseline.py

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis

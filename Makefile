# Everything a fresh machine needs: `make demo` and `make test` create the virtual environment,
# install torch (the CPU wheel), build and install ltnet, then run. torch comes from the configured
# sources where they hold it without the network (a find-links folder, as on CI), else from PyTorch's
# CPU index where that answers (PyPI alone gives the CUDA build): build_support/torch_source.py.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
TORCH_VERSION := 2.13.0
# The editable install records the package's file list, so new Python files need a reinstall too.
SOURCES := pyproject.toml CMakeLists.txt $(wildcard csrc/*.cpp csrc/*.h) build_support/torch_requirement.py build_support/torch_source.py \
           $(shell find ltnet -name "*.py" -not -path "*/__pycache__/*")

.PHONY: install demo test bench clean lint format

# Stamp file: rebuilt when the build inputs change. The install is editable (Python edits are live)
# and built without isolation against the venv's torch (the wheel then requires torch>=2.10, not
# this release: the kernels use torch's stable ABI).
$(BIN)/.ltnet-installed: $(SOURCES)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==$(TORCH_VERSION) $$($(BIN)/python build_support/torch_source.py $(TORCH_VERSION))
	$(BIN)/pip install --quiet "scikit-build-core>=1.2" cmake ninja
	$(BIN)/pip install --quiet --no-build-isolation -e ".[test,demo]"
	touch $@

install: $(BIN)/.ltnet-installed

demo: install
	$(BIN)/ltnet predict --demo -o demo_out/motorcycle.png --save-npy

test: install
	$(BIN)/pytest -q

bench: install
	$(BIN)/python -m bench.kernels --json build/bench/kernels.json

# Style: ruff (lint + format check) for Python, clang-format for the kernels. `make format` fixes.
LINT_TOOLS := $(BIN)/.lint-tools
PY_SOURCES := ltnet tests bench build_support
CXX_SOURCES := $(wildcard csrc/*.cpp csrc/*.h)
$(LINT_TOOLS): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet "ruff==0.17.7" "clang-format==23.1.5"
	touch $@

lint: $(LINT_TOOLS)
	$(BIN)/ruff check $(PY_SOURCES)
	$(BIN)/ruff format --check $(PY_SOURCES)
	$(BIN)/clang-format --dry-run --Werror $(CXX_SOURCES)

format: $(LINT_TOOLS)
	$(BIN)/ruff check --fix $(PY_SOURCES)
	$(BIN)/ruff format $(PY_SOURCES)
	$(BIN)/clang-format -i $(CXX_SOURCES)

clean:
	rm -rf build $(VENV)

# Sanitizer build (ASan + UBSan) in build/asan with its own venv build/asan-venv; ARGS="..." passes
# pytest arguments (default: the operator tests). See docs/reliability.md.
.PHONY: test-asan
test-asan:
	PYTHON=$(PYTHON) TORCH_VERSION=$(TORCH_VERSION) tools/asan.sh $(ARGS)

# One wheel built against this venv's torch, its operator tests run under several torch releases
# (TORCH_VERSIONS="..." to choose them); the report is build/abi/report.txt. See tools/test_abi.sh.
.PHONY: test-abi
test-abi: install
	PYTHON=$(PYTHON) BUILD_VENV=$(VENV) tools/test_abi.sh

# The tests whose result depends on the instruction set, under each level this CPU can emulate
# (oneDNN's ONEDNN_MAX_CPU_ISA with ATen's ATEN_CPU_CAPABILITY; ISA_LEVELS="..." to choose them);
# the report is build/isa/report.txt, one line per level. See tools/test_isa.sh.
.PHONY: test-isa
test-isa: install
	BUILD_VENV=$(VENV) tools/test_isa.sh

# The two commands of the README: `make demo` and `make test`. Each creates the environment first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Where the CPU build of torch comes from. This machine finds torch-2.13.0+cpu through pip's find-links;
# elsewhere `make venv TORCH_INDEX=https://download.pytorch.org/whl/cpu` (plain PyPI gives the CUDA build).
TORCH_INDEX ?=

.PHONY: venv demo test bench clean

# open3d's wheel needs libusb at import time; install it when missing (Debian/Ubuntu, as root).
$(STAMP): pyproject.toml
	@ldconfig -p | grep -q libusb-1.0.so.0 || (apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || \
		(apt-get update -q >/dev/null && apt-get install -y -q libusb-1.0-0 >/dev/null)) || \
		(echo "gtr: please install libusb-1.0-0 (needed by open3d)"; exit 1)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q $(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX)) -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/gtr demo output=runs/demo

test: $(STAMP)
	$(BIN)/python -m pytest tests

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_synth.py

clean:
	rm -rf $(VENV) runs multirun outputs

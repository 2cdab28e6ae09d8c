# flyanchor front door. `make run` and `make test` each install everything they need.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.flyanchor-installed
OUT    ?= out/demo
SEED   ?= 0

.PHONY: run test bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $(STAMP)

## Run the main job (until the simulated mission lands: the core-library demonstration).
run: $(STAMP)
	$(BIN)/flyanchor demo --seed $(SEED) --out $(OUT)

## Run the test suite.
test: $(STAMP)
	$(BIN)/python -m pytest

## Benchmarks (installs the optional Open3D comparison; needs Debian's libusb-1.0-0).
bench: $(STAMP)
	@if [ "$$(id -u)" = 0 ] && ! ldconfig -p | grep -q libusb-1.0.so.0; then \
		apt-get update -qq && apt-get install -y -qq libusb-1.0-0; fi
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test,bench]'
	$(BIN)/flyanchor bench --out out/bench.json

clean:
	rm -rf $(VENV) out .pytest_cache

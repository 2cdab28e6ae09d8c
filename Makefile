# flyanchor front door. `make run` and `make test` each install everything they need.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.flyanchor-installed
OUT    ?= out/run
SEED   ?= 0

.PHONY: run test bench clean

# Debian libraries: EGL + Mesa for MuJoCo's headless rendering. Installed only when missing and root.
SYSTEM_LIBS := libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libgbm1 libusb-1.0-0

$(STAMP): pyproject.toml
	@if ! ldconfig -p | grep -q 'libEGL.so.1' || ! ldconfig -p | grep -q 'libusb-1.0.so.0' || ! ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1; then \
		if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(SYSTEM_LIBS); \
		else echo "please install the Debian packages: $(SYSTEM_LIBS)"; exit 1; fi; fi
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $(STAMP)

## Run the main job: the simulated mission in the default scene (four_frames, shipped YOLO detector).
run: $(STAMP)
	MUJOCO_GL=egl $(BIN)/flyanchor run --seed $(SEED) --out $(OUT)

## Run the test suite.
test: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python -m pytest

## Benchmarks (installs the optional Open3D comparison).
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test,bench]'
	$(BIN)/flyanchor bench --out out/bench.json

clean:
	rm -rf $(VENV) out .pytest_cache

# flyanchor front door. `make run` and `make test` each install everything they need.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.flyanchor-installed
OUT    ?= out/run
SEED   ?= 0

.PHONY: run test test-fast lint bench lock clean

# Debian libraries: EGL + Mesa for MuJoCo's headless rendering. Installed only when missing and root.
SYSTEM_LIBS := libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libgbm1 libusb-1.0-0

# Installs the exact versions of requirements.lock (the closure of .[test,cluster] for Python 3.11 on
# linux x86_64), then flyanchor itself without resolving anything again.
$(STAMP): pyproject.toml requirements.lock
	@if ! ldconfig -p | grep -q 'libEGL.so.1' || ! ldconfig -p | grep -q 'libusb-1.0.so.0' || ! ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1; then \
		if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(SYSTEM_LIBS); \
		else echo "please install the Debian packages: $(SYSTEM_LIBS)"; exit 1; fi; fi
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps -e .
	touch $(STAMP)

## Run the main job: the simulated mission in the default scene (four_frames, shipped YOLO detector).
run: $(STAMP)
	MUJOCO_GL=egl $(BIN)/flyanchor run --seed $(SEED) --out $(OUT)

## Lint (ruff, the rules in pyproject.toml).
lint: $(STAMP)
	test -x $(BIN)/ruff || $(BIN)/python -m pip install --quiet --disable-pip-version-check ruff==0.17.8
	$(BIN)/ruff check flyanchor tests scripts

## Run the test suite.
test: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python -m pytest

## The test suite without the tests marked slow (whole missions, real UDP links, long simulations).
test-fast: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python -m pytest -m "not slow"

## Benchmarks (installs the optional Open3D comparison).
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test,bench]'
	$(BIN)/flyanchor bench --out out/bench.json

## Regenerate requirements.lock from pyproject.toml (pip-tools' pip-compile; pins already in the lock are
## kept, `make lock UPGRADE=1` moves every package to its newest release).
lock:
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check pip-tools==7.7.0
	CUSTOM_COMPILE_COMMAND="make lock" $(BIN)/pip-compile --quiet --extra test --extra cluster --strip-extras \
		--no-emit-index-url --no-emit-find-links --no-emit-trusted-host $(if $(UPGRADE),--upgrade) \
		--output-file requirements.lock pyproject.toml

clean:
	rm -rf $(VENV) out .pytest_cache

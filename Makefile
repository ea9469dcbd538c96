# Two commands for a fresh machine: `make demo` and `make test`.
# Both install exactly the set pinned in uv.lock (uv sync --locked fails if pyproject.toml and
# the lock disagree); `make lock` refreshes the lock on purpose.
PYTHON ?= python3
UV_VERSION := 0.13.15
TOOLS := .tools
UV := $(shell command -v uv 2>/dev/null || echo $(TOOLS)/bin/uv)
VENV := .venv
BIN := $(VENV)/bin
export UV_PROJECT_ENVIRONMENT := $(VENV)

.PHONY: demo test lint lock upgrade bench reproduce system-deps sync sync-dev clean firmware firmware-deps

# Bootstrap uv from the package index when the machine has none.
$(TOOLS)/bin/uv:
	$(PYTHON) -m venv $(TOOLS)
	$(TOOLS)/bin/python -m pip install -q --disable-pip-version-check "uv==$(UV_VERSION)"

# Bytecode is written at install (uv's packages, then the project's own modules), not left to
# each process: where PYTHONDONTWRITEBYTECODE is set (here, and in many container images) every
# process otherwise compiled every module it imported, 0.2 s of each start (0.54-0.58 s of a
# sweep worker's imports, 0.34-0.35 s with bytecode). Later syncs only check it.
COMPILE_SOURCES := $(BIN)/python -m compileall -q -j 0 ftsmc envs >/dev/null

# The base and the extras the README's commands use (ftsmc view, ftsmc identify).
sync: | $(UV)
	$(UV) sync --locked --quiet --compile-bytecode --extra identify --extra viewer
	$(COMPILE_SOURCES)

sync-dev: | $(UV)
	$(UV) sync --locked --quiet --compile-bytecode --extra dev
	$(COMPILE_SOURCES)

# Debian packages the tests need (Xvfb, Mesa's software Vulkan for the Rerun viewer screenshot).
system-deps:
	@bash scripts/install_system_deps.sh

# The C firmware (firmware/): the host build and the Cortex-M4 images (QEMU mps2-an386, and the
# STM32F446 Nucleo board port), with the Debian cross toolchain and QEMU it needs.
firmware-deps:
	@bash scripts/install_system_deps.sh firmware

firmware: firmware-deps
	$(MAKE) -C firmware all

demo: sync
	$(BIN)/ftsmc run swingup --out runs/demo --overwrite --no-progress

test: sync-dev system-deps firmware
	$(UV) lock --check --quiet
	$(BIN)/ruff check .
	# Logic tests on three workers, test by test (work stealing evens out the long tests; the
	# emulator soak, two minutes mostly asleep, starts first), then the real-time emulator and
	# viewer tests one at a time (tests/conftest.py: SERIAL_FILES, markers serial and realtime).
	$(BIN)/python -m pytest -q -n 3 --dist worksteal -m "not serial"
	$(BIN)/python -m pytest -q -m serial

lint: sync-dev
	$(BIN)/ruff check .

lock: | $(UV)
	$(UV) lock

upgrade: | $(UV)
	$(UV) lock --upgrade

bench: sync
	$(BIN)/ftsmc bench

reproduce: sync
	$(BIN)/ftsmc reproduce --out runs/reproduce

clean:
	rm -rf $(VENV) $(TOOLS) build dist *.egg-info runs firmware/build

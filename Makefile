# The two commands of the README: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# `make run` installs what the console needs; `make test` adds the test tools, Ray (the virtual
# study over many machines) and PyTorch (training and evaluating NNPC's predictor).
RUN_STAMP := $(VENV)/.installed-run
TEST_STAMP := $(VENV)/.installed-test

.PHONY: run test install install-test system lint types unit clean

$(RUN_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --disable-pip-version-check -q -e .
	touch $(RUN_STAMP)

$(TEST_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --disable-pip-version-check -q -e '.[dev,ray,nnpc,lsl]'
	touch $(TEST_STAMP)

install: $(RUN_STAMP)

install-test: $(TEST_STAMP)

# The console on COMANIP_HOST:COMANIP_PORT (default 127.0.0.1:8000), the simulated lab in real time.
run: install
	$(BIN)/comanip serve

lint: install-test
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

types: install-test
	$(BIN)/mypy

# System packages the tests need: a PostgreSQL server (the tests start their own on loopback)
# and Debian's Chromium (the browser tests drive it with playwright; never `playwright install`).
system:
	@PKGS=""; \
	if ! command -v initdb >/dev/null 2>&1 && ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1; then PKGS="$$PKGS postgresql"; fi; \
	if [ ! -x /usr/bin/chromium ]; then PKGS="$$PKGS chromium fonts-dejavu-core"; fi; \
	if [ -n "$$PKGS" ]; then \
		echo "installing$$PKGS (apt)"; \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -q && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q --no-install-recommends $$PKGS; \
	fi

# The long runs (marked slow; each has a cheaper twin) are left to `.venv/bin/pytest -m slow`.
# Two passes: what does not keep real time on two processes at once, then alone what does
# (marked realtime in tests/conftest.py).
unit: install-test system
	$(BIN)/pytest -m "not slow and not realtime" -n 2 --dist loadfile
	$(BIN)/pytest -m "not slow and realtime"

test: lint types unit

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache

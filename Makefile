# make run  : set up everything on a fresh machine, then run the main job.
# make test : the same set-up, then the whole test suite.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Offscreen MuJoCo rendering: EGL (preferred) and OSMesa (fallback); time(1) for the benchmarks.
DEBIAN_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 time

.PHONY: run test setup system-packages server bench-d3rlpy clean

setup: system-packages $(STAMP)

system-packages:
	@missing=""; for p in $(DEBIAN_PACKAGES); do \
	  dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

# torch/torchvision first, pinned: pip takes them from this machine's local wheels. Then everything
# at the versions in constraints.txt, the ones the suite last passed with.
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

run: setup
	$(BIN)/pi2vec run

server: setup
	$(BIN)/pi2vec server

# A bound on the suite (16-19 min on 2 cores): a hang ends as a failure that shows where it hung
# (pytest prints the interrupted test's stack and the slowest tests), not as a silent CI timeout.
# 75 min: a slow machine still finishes, and set-up + 75 min stays inside CI's 90.
TEST_TIME_LIMIT ?= 75m
test: setup
	timeout --signal=INT --kill-after=90 $(TEST_TIME_LIMIT) $(BIN)/python -m pytest -q --durations=25

# Benchmark extra only (bench/fqe_vs_d3rlpy.py): d3rlpy pins gymnasium 1.0, so it gets its own venv.
bench-d3rlpy:
	test -x .venv-d3rlpy/bin/python || $(PYTHON) -m venv .venv-d3rlpy
	.venv-d3rlpy/bin/pip install -q torch==2.14.1 d3rlpy==2.8.1

clean:
	rm -rf $(VENV) pi2vec-store reports

# WaveDriver workspace.  Two commands do everything from a fresh clone:
#   make demo   set up (if needed) and run the main job
#   make test   set up (if needed), lint, and run the whole test suite (what CI runs)
# Also: make lint (ruff + mypy, settings in pyproject.toml), make test-fast (the unit tier: no ROS, no browser).
SHELL := /bin/bash
.ONESHELL:
.SHELLFLAGS := -euo pipefail -c
ENV := set +u; source tools/env.sh; set -u
# Optional extras (each =0 skips it; its tests then skip): NN=1 installs PyTorch (CPU) for the neural-network
# controllers, FPGA=1 rule4ml (TensorFlow, ~2.6 GB) for the FPGA predictions of the NN controller, AOT=1 aotpy
# for `wavedriver export --aot` (the Adaptive Optics Telemetry standard).
NN ?= 1
FPGA ?= 1
AOT ?= 1
PYTEST_ARGS ?=
# pytest-xdist processes (0: all tests in one process).  Unset, `make test` runs one more than the cores: its
# graph tests spend part of their time waiting for discovery and child processes (2-core VM: 148.6 s with 2
# workers, 133 s with 3, the same CPU time); the unit tier computes, so `make test-fast` runs one per core.
# Each test module runs whole in one worker, so its module-scoped runs happen once; conftest gives each
# worker its own block of ROS domains.
PYTEST_WORKERS ?=
CORES := $(shell nproc 2>/dev/null || echo 1)
XDIST = -n $(or $(PYTEST_WORKERS),$(1)) --dist loadfile
# One BLAS/OpenMP thread per test process unless set: the xdist workers already fill the cores, and
# OpenBLAS threads spinning against each other cost more than they gain (unit tier 32 s -> 26 s here).
ONE_THREAD := export OPENBLAS_NUM_THREADS=$${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} MKL_NUM_THREADS=$${MKL_NUM_THREADS:-1}
# Python may cache bytecode during the tests even where PYTHONDONTWRITEBYTECODE is set (as on this VM): each
# xdist worker and node process imports the same modules, and pytest rewrites every test module's asserts
# again unless it may keep the result (unit tier, three interleaved pairs: 27.2/28.8/28.7 s without cached
# bytecode, 27.0/27.8/26.3 s with it).
PYCACHE := unset PYTHONDONTWRITEBYTECODE

.PHONY: env demo lint test test-fast lock lock-fpga clean system-deps torch fpga aot

env:
	@tools/setup_env.sh

torch: env
	@tools/install_torch.sh "$(NN)"

fpga: torch
	@tools/install_fpga.sh "$(FPGA)"

aot: env
	@tools/install_aot.sh "$(AOT)"

system-deps:
	@tools/system_deps.sh

demo: env
	@$(ENV)
	tools/demo.sh

# ruff on every Python file; mypy on the ROS-free library modules: the packages' modules outside
# nodes/ that do not import rclpy.  Settings for both in pyproject.toml.
LIBRARY_DIRS := src/wavedriver_sim/wavedriver_sim src/wavedriver_wfs/wavedriver_wfs src/wavedriver_control/wavedriver_control
lint: env
	@$(ENV)
	status=0
	echo "[lint] ruff check"
	ruff check --output-format concise . || status=1
	library=$$(grep -rLE '^\s*(import|from) rclpy\b' --include='*.py' $(LIBRARY_DIRS) | grep -v '/nodes/' | sort)
	echo "[lint] mypy on $$(wc -w <<< "$$library") ROS-free library modules"
	mypy $$library || status=1
	exit $$status

test: env torch fpga aot system-deps lint
	@$(ENV)
	export ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( (RANDOM % 100) + 100 ))}
	$(ONE_THREAD)
	$(PYCACHE)
	echo "[test] ROS_DOMAIN_ID=$$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=$$ROS_AUTOMATIC_DISCOVERY_RANGE"
	python -m pytest tests $(call XDIST,$(shell echo $$(($(CORES) + 1)))) $(PYTEST_ARGS)

# The unit tier only (markers assigned in tests/conftest.py): no ROS processes, no browser.
test-fast: env torch fpga aot
	@$(ENV)
	export ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( (RANDOM % 100) + 100 ))}
	$(ONE_THREAD)
	$(PYCACHE)
	python -m pytest tests -m unit $(call XDIST,$(CORES)) $(PYTEST_ARGS)

# Re-pin every package: fresh venv from requirements.txt plus the NN and AOT extras, freeze into constraints.txt.
lock:
	@rm -rf .lock-venv && python3 -m venv .lock-venv
	.lock-venv/bin/pip install -q -r requirements.txt 2>&1 | grep -v "is ignored" || true
	.lock-venv/bin/pip install -q "torch==2.13.0" "aotpy==3.2.1" "setuptools<80" 2>&1 | grep -v "is ignored" || true
	{ echo "# Exact versions of every package in .venv, incl. the optional NN extra (torch) and AOT extra (aotpy)."; \
	  echo "# Regenerate with: make lock"; .lock-venv/bin/pip freeze --all | grep -v "^pip==" | sed "s/+cpu$$//"; } > constraints.txt
	rm -rf .lock-venv

# Re-pin the optional extra `fpga`: the same fresh venv plus rule4ml; constraints-fpga.txt gets what it adds
# to constraints.txt (with constraints.txt as constraints, so a conflict with a pin fails here).
lock-fpga:
	@rm -rf .lock-venv && python3 -m venv .lock-venv
	.lock-venv/bin/pip install -q -r requirements.txt -c constraints.txt 2>&1 | grep -v "is ignored" || true
	.lock-venv/bin/pip install -q -c constraints.txt "torch==2.13.0" "setuptools<80" 2>&1 | grep -v "is ignored" || true
	.lock-venv/bin/pip install -q -c constraints.txt "rule4ml==0.2.0" 2>&1 | grep -v "is ignored" || true
	.lock-venv/bin/python -c "import importlib.metadata as m; m.version('rule4ml')"  # stops here on a conflict
	{ echo "# Exact versions of the packages the optional extra 'fpga' (rule4ml) adds to .venv, on top of constraints.txt"; \
	  echo "# (which it leaves unchanged: numpy, scipy, torch, ... keep their pins).  Regenerate with: make lock-fpga"; \
	  .lock-venv/bin/pip freeze --all | grep -v "^pip==" | sed "s/+cpu$$//" | grep -vxF -f <(grep -v "^#" constraints.txt); \
	} > constraints-fpga.txt
	rm -rf .lock-venv

clean:
	rm -rf build install log .venv

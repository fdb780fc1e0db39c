# Two commands do all the set-up on a fresh machine (Debian 12, Python 3.11):
#   make demo   - builds .venv from the pinned requirements and runs the main job: the live
#                 ROS 2 demo (simulator, tracker, recorder as processes; Tables 6-11 printed)
#   make test   - builds .venv the same way and runs the whole test suite
# ROS 2 Jazzy comes from PyPI wheels pinned in requirements.txt; discovery stays on this machine.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
export ROS_LOG_DIR := $(CURDIR)/$(OUT)/ros_log
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)
export MPLBACKEND := Agg

.PHONY: demo test study report bags figures bench venv clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py package.xml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --disable-pip-version-check -r requirements.txt
	$(BIN)/pip install -q --disable-pip-version-check --no-deps -e .
	$(BIN)/python -m compileall -q dmf_cpva_ros
	touch $@

demo: $(STAMP)
	$(BIN)/dmf-cpva vehicle-tests --out $(OUT)/vehicle_tests

report: $(STAMP)
	$(BIN)/dmf-cpva report --out $(OUT)/report

bags: $(STAMP)
	$(BIN)/dmf-cpva vehicle-tests --out bags

# every figure of README.md and docs/ from the current chains and bags/ (after `make bags`)
figures: $(STAMP)
	$(BIN)/dmf-cpva report --out $(OUT)/report
	cp $(addprefix $(OUT)/report/,tables_4_5.png fig19_rl_study.png fig40_41.png \
	   waterfall_runup_dmf.png time_2000rpm.png) docs/
	$(BIN)/python scripts/plot_runup_bags.py bags docs/fig40_runup_bags.png
	$(BIN)/python scripts/dashboard_screenshot.py bags/runup_bifilar docs/dashboard.png

study: $(STAMP)
	$(BIN)/dmf-cpva study --out $(OUT)/study

test: $(STAMP)
	$(BIN)/python -m pytest -q test

# byte-compiled first: with PYTHONDONTWRITEBYTECODE set (as on this machine) an edited module
# would otherwise be compiled from source by every process (~75 ms of each start-up)
bench: $(STAMP)
	$(BIN)/python -m compileall -q dmf_cpva_ros
	$(BIN)/python scripts/bench_integrator.py
	$(BIN)/python scripts/bench_tracking.py
	$(BIN)/python scripts/bench_live.py
	$(BIN)/python scripts/bench_sweep.py
	$(BIN)/python scripts/bench_player.py

clean:
	rm -rf $(VENV) $(OUT) build install log

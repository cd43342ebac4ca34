# Entry points of the backlash workspace.
#
# Every target that needs the Python/ROS environment first runs
# `scripts/setup.sh --if-stale`, which returns at once when .venv and the
# colcon build match the requirement files and src/, and (re)builds them
# otherwise. So on a fresh clone `make test` or `make demo` is all it takes.
#
#   make setup                    create .venv and build src/ (idempotent)
#   make test [PYTEST_ARGS=...]   pytest tests/ inside the environment
#   make demo [DEMO_ARGS=...]     python -m backlash_controller.demo -> results/demo (closed loop)
#   make bench [BENCH_ARGS=...]   python -m powertrain_sim.bench -> results/bench
#   make clean                    remove build/ install/ log/ results/ and the stamp
#   make distclean                clean, and remove .venv too

# Recipes source env.sh, which is bash.
SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
.DEFAULT_GOAL := help

ROOT := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))

# Keep DDS discovery on this machine unless the caller chose otherwise, so
# parallel runs (and CI) never see or disturb nodes on other hosts.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

PYTEST_ARGS ?=
# Per-test limit (pytest-timeout): one hung test fails instead of eating CI.
PYTEST_TIMEOUT ?= 300
DEMO_ARGS ?=
BENCH_ARGS ?=

# Prefix for a recipe line that runs inside the workspace environment.
IN_ENV := cd "$(ROOT)" && source ./env.sh &&

.PHONY: help setup ensure-setup test demo bench clean distclean

help:
	@sed -n 's/^#   make /  make /p' "$(ROOT)/Makefile"

setup:
	@bash "$(ROOT)/scripts/setup.sh"

# Not meant to be called directly: the prerequisite of every env target.
ensure-setup:
	@bash "$(ROOT)/scripts/setup.sh" --if-stale

# pytest exits 5 when it collected no test at all; that is reported and,
# like any non-zero exit, fails the target.
test: ensure-setup
	@$(IN_ENV) rc=0; \
	python -m pytest tests/ -ra --timeout=$(PYTEST_TIMEOUT) $(PYTEST_ARGS) || rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests (exit 5): failing" >&2; fi; \
	exit $$rc

demo: ensure-setup
	$(IN_ENV) python -m backlash_controller.demo --out results/demo $(DEMO_ARGS)

bench: ensure-setup
	$(IN_ENV) python -m powertrain_sim.bench --out results/bench $(BENCH_ARGS)

clean:
	cd "$(ROOT)" && rm -rf build install log results .venv/.setup-stamp

distclean: clean
	cd "$(ROOT)" && rm -rf .venv

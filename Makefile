# Entry points of the backlash workspace.
#
# Every target that needs the Python/ROS environment first runs
# `scripts/setup.sh --if-stale`, which returns at once when .venv and the
# colcon build match the requirement files and src/, and (re)builds them
# otherwise. So on a fresh clone `make test` or `make demo` is all it takes.
#
#   make setup                    create .venv and build src/ (idempotent)
#   make lint                     ruff check of src/ and tests/ (rules: ruff.toml)
#   make test [PYTEST_ARGS=...]   make lint, then pytest tests/ inside the environment
#   make demo [DEMO_ARGS=...]     python -m backlash_controller.demo -> results/demo (closed loop)
#   make bench [BENCH_ARGS=...]   python -m powertrain_sim.bench -> results/bench, then make bench-tables
#   make bench-tables             BENCHMARKS.md's generated tables from results/bench/*.json
#   make hil [HIL_ARGS=...]       python -m backlash_controller.hil -> results/hil (closed loop on CAN)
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
HIL_ARGS ?=

# Prefix for a recipe line that runs inside the workspace environment.
IN_ENV := cd "$(ROOT)" && source ./env.sh &&

.PHONY: help setup ensure-setup lint test demo hil bench bench-tables clean distclean

help:
	@sed -n 's/^#   make /  make /p' "$(ROOT)/Makefile"

setup:
	@bash "$(ROOT)/scripts/setup.sh"

# Not meant to be called directly: the prerequisite of every env target.
ensure-setup:
	@bash "$(ROOT)/scripts/setup.sh" --if-stale

# ruff (pinned in requirements/base.txt, so in .venv); a finding fails the
# target, and with it `make test`, which runs it first.
lint: ensure-setup
	@$(IN_ENV) python -m ruff check .

# pytest exits 5 when it collected no test at all; that is reported and,
# like any non-zero exit, fails the target.
test: lint
	@$(IN_ENV) rc=0; \
	python -m pytest tests/ -ra --timeout=$(PYTEST_TIMEOUT) $(PYTEST_ARGS) || rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests (exit 5): failing" >&2; fi; \
	exit $$rc

# --force: results/demo and results/bench belong to these targets (a folder
# from before the result marker existed is replaced too).
demo: ensure-setup
	$(IN_ENV) python -m backlash_controller.demo --out results/demo --force $(DEMO_ARGS)

# the best bus available: SocketCAN vcan0 where it exists, else a python-can-remote
# server on 127.0.0.1 that the target starts and stops itself
hil: ensure-setup
	$(IN_ENV) python -m backlash_controller.hil --out results/hil --force $(HIL_ARGS)

# the tables are regenerated from what was measured even when a target was
# missed; the target's exit code is the benchmark's (non-zero on a miss)
bench: ensure-setup
	@$(IN_ENV) rc=0; \
	python -m powertrain_sim.bench --out results/bench --force $(BENCH_ARGS) || rc=$$?; \
	python -m powertrain_sim.bench_tables --bench results/bench --file BENCHMARKS.md || rc=$$((rc ? rc : $$?)); \
	exit $$rc

bench-tables: ensure-setup
	$(IN_ENV) python -m powertrain_sim.bench_tables --bench results/bench --file BENCHMARKS.md

clean:
	cd "$(ROOT)" && rm -rf build install log results .venv/.setup-stamp

distclean: clean
	cd "$(ROOT)" && rm -rf .venv

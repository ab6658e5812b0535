# flash_ros: every target does its own set-up (venv, pip install, colcon build) and is idempotent.
SHELL := /bin/bash
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
REPLICA_DIR ?= data/replica
SHARED ?= ../shared/ngsim
export PATH := $(CURDIR)/$(BIN):$(PATH)

.PHONY: demo test lint build venv replica maps bags models bench clean

demo: build
	@source install/setup.sh && $(BIN)/python -m flash_ros.cli.demo

test: build
	$(BIN)/ruff check flash_ros test benchmarks
	@source install/setup.sh && $(BIN)/python -m pytest -q test

lint: venv
	$(BIN)/ruff check flash_ros test benchmarks

venv: $(VENV)/.installed

$(VENV)/.installed: requirements.txt
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q -r requirements.txt
	@touch $@

# colcon builds the ament_python package into install/ (ament index + lib/flash_ros/<tools>)
build: venv
	@mkdir -p log
	@$(BIN)/colcon build --merge-install --paths . > /dev/null 2>log/colcon-build.err \
	  || { cat log/colcon-build.err; exit 1; }
	@test -f install/share/ament_index/resource_index/packages/flash_ros \
	  || { echo "colcon did not build flash_ros as ament_python (no ament index entry)"; exit 1; }

# The six 15-minute replica files (simulated, not NGSIM): about 2 min on 2 cores.
replica: $(REPLICA_DIR)/.done
$(REPLICA_DIR)/.done:
	@test -x .replica-venv/bin/python || $(PY) -m venv .replica-venv
	.replica-venv/bin/pip install -q eclipse-sumo==1.28.0 numpy==2.4.6
	cd $(SHARED)/replica && $(CURDIR)/.replica-venv/bin/python make_replica.py --all --out $(CURDIR)/$(REPLICA_DIR)
	@touch $@

maps: venv
	$(BIN)/python -m flash_ros.cli.build_maps --geometry $(SHARED)/geometry --out config/maps

bags: venv replica
	$(BIN)/python -m flash_ros.cli.make_bundled_bags --shared $(SHARED) --replica $(REPLICA_DIR) --out bags

models: venv replica
	$(BIN)/python -m flash_ros.cli.train --replica $(REPLICA_DIR) --us101 $(SHARED)/us101/us101_subset_0750am-0805am.csv.gz --out flash_ros/models

bench: build
	@source install/setup.sh && for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf build install log

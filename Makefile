# flash_ros: every target does its own set-up (venv, pip install, colcon build) and is idempotent.
SHELL := /bin/bash
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
REPLICA_DIR ?= data/replica
SHARED ?= ../shared/ngsim
export PATH := $(CURDIR)/$(BIN):$(PATH)

.PHONY: demo test test-noble test-interfaces lint build venv replica maps bags models bench clean

demo: build
	@source install/setup.sh && $(BIN)/python -m flash_ros.cli.demo

test: build test-interfaces
	$(BIN)/ruff check flash_ros test benchmarks
	@source install/setup.sh && $(BIN)/python -m pytest -q test
	@$(MAKE) --no-print-directory test-noble

# The ROS-free suite again on ROS 2 Jazzy's platform, Ubuntu 24.04: Python 3.12 and apt's numpy 1.26.4 etc.
# (requirements-noble.txt) in .venv-noble. The tests marked ros / torch are skipped there and reported as such;
# the run fails unless tests of every ROS-free area passed (test/conftest.py).
NOBLE_VENV := .venv-noble
NOBLE_PY_VERSION := 3.12.1
test-noble: $(NOBLE_VENV)/.installed
	@PATH=$(CURDIR)/$(NOBLE_VENV)/bin:$$PATH PYTHONPATH=$(CURDIR) \
	  $(NOBLE_VENV)/bin/python -m pytest -q --without ros,torch test

$(NOBLE_VENV)/.installed: requirements-noble.txt
	@for py in "$${NOBLE_PY:-}" "$$(pyenv root 2>/dev/null)/versions/$(NOBLE_PY_VERSION)/bin/python" \
	    "$$HOME/.pyenv/versions/$(NOBLE_PY_VERSION)/bin/python" "$$(command -v python3.12)"; do \
	  test -n "$$py" && "$$py" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null && break; py=; \
	done; \
	test -n "$$py" || { echo "test-noble: no Python 3.12 found (NOBLE_PY, pyenv's $(NOBLE_PY_VERSION), python3.12 on" \
	  "PATH): pyenv install $(NOBLE_PY_VERSION), or make test-noble NOBLE_PY=/path/to/python3.12" >&2; exit 1; }; \
	echo "test-noble: $$py ($$("$$py" --version)) -> $(NOBLE_VENV)"; rm -rf $(NOBLE_VENV) && "$$py" -m venv $(NOBLE_VENV)
	$(NOBLE_VENV)/bin/pip install -q -r requirements-noble.txt
	@touch $@

lint: venv
	$(BIN)/ruff check flash_ros test benchmarks

venv: $(VENV)/.installed

$(VENV)/.installed: requirements.txt
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q -r requirements.txt
	@touch $@

# colcon builds flash_msgs (ament_cmake, rosidl) and flash_ros (ament_python) into install/.
# AMENT_PREFIX_PATH = the venv: the PyPI wheels' ament index, where rosidl finds its generators.
# --paths: the two packages only (test/interfaces/ is built by test-interfaces, never into install/).
build: venv
	@mkdir -p log
	@AMENT_PREFIX_PATH=$(CURDIR)/$(VENV) $(BIN)/colcon build --merge-install --paths . interfaces/flash_msgs \
	  --cmake-args -DBUILD_TESTING=OFF > /dev/null 2>log/colcon-build.err \
	  || { cat log/colcon-build.err; exit 1; }
	@test -f install/share/ament_index/resource_index/packages/flash_ros \
	  || { echo "colcon did not build flash_ros as ament_python (no ament index entry)"; exit 1; }
	@test -f install/share/ament_index/resource_index/rosidl_interfaces/flash_msgs \
	  || { echo "colcon did not build the flash_msgs interfaces (no ament index entry)"; exit 1; }

# TEST ONLY: the stand-in of Autoware's autoware_perception_msgs (test/interfaces/), in its own
# prefix test/interfaces/install so that nothing of it lands beside flash_ros in install/.
TEST_IFACE := test/interfaces
test-interfaces: venv
	@mkdir -p log
	@AMENT_PREFIX_PATH=$(CURDIR)/$(VENV) $(BIN)/colcon build --merge-install --paths $(TEST_IFACE)/autoware_perception_msgs \
	  --build-base $(TEST_IFACE)/build --install-base $(TEST_IFACE)/install --cmake-args -DBUILD_TESTING=OFF \
	  > /dev/null 2>log/colcon-test-interfaces.err || { cat log/colcon-test-interfaces.err; exit 1; }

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

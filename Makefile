# ctrlz: `make test` runs the test suite, `make demo` the supervised-training demo.
# Both create the virtual environment in .venv themselves.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.ctrlz-deps
PACKAGES := ctrlz_msgs_py ctrlz_ros agent_node
PYTEST_ARGS ?=
# pytest-xdist workers: the integration tests mostly wait on other processes (DDS, a node
# starting), so twice the cores keeps both busy. Each worker draws its tests' ROS domains from
# the machine-wide flock'd pool (tests/conftest.py). TEST_WORKERS=0: one process.
TEST_WORKERS ?= 4
XDIST := -n $(TEST_WORKERS) --dist loadfile
DEMO_ARGS ?=

.PHONY: venv sb3-deps install lint test test-all test-fast bench bench-deps demo supervisor colcon-venv clean

$(STAMP): requirements.txt constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -r requirements.txt -c constraints.txt
	touch $@

venv: $(STAMP)

# The optional Stable-Baselines3 extra (ctrlz_msgs_py.sb3): the tests use it, so `make test`
# installs it; the runtime does not need it.
SB3_STAMP := $(VENV)/.ctrlz-sb3
$(SB3_STAMP): requirements-sb3.txt $(STAMP)
	$(PY) -m pip install --quiet -r requirements-sb3.txt -c constraints.txt
	touch $@

sb3-deps: $(SB3_STAMP)

# The optional Ray extra (python -m experiments run --backend ray): the default install stays
# lean; `make test` installs it so that the Ray backend's test runs.
.PHONY: ray-deps
RAY_STAMP := $(VENV)/.ctrlz-ray
$(RAY_STAMP): requirements-ray.txt $(STAMP)
	$(PY) -m pip install --quiet -r requirements-ray.txt -c constraints.txt
	touch $@

ray-deps: $(RAY_STAMP)

# The three ament_python packages, installed (not editable) so that data_files lay out
# the ament index and lib/<pkg>/<exe> under the venv prefix, exactly as colcon would.
install: $(STAMP)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation --force-reinstall $(addprefix ./,$(PACKAGES))

# ruff (pinned) with the rules in ruff.toml; it runs before the tests.
lint: $(STAMP)
	$(PY) -m ruff check .

# make test: everything but the `long` tests (studies, long fault loops, builds, Ray), a few
# minutes; make test-all: every test (with colcon for the build tests), what CI runs.
test: install lint sb3-deps ray-deps
	bash scripts/with_env.sh $(PY) -m pytest $(XDIST) -m "not long" $(PYTEST_ARGS)

test-all: install lint sb3-deps ray-deps colcon-venv
	bash scripts/with_env.sh $(PY) -m pytest $(XDIST) $(PYTEST_ARGS)

test-fast: install lint
	bash scripts/with_env.sh $(PY) -m pytest $(XDIST) tests/unit $(PYTEST_ARGS)

# Benchmarks print figures; they are not tests. bench-deps adds Stable-Baselines3 for the
# like-for-like trainer comparison.
bench-deps: install
	$(PY) -m pip install --quiet -r requirements-bench.txt -c constraints.txt

bench: bench-deps
	bash scripts/with_env.sh $(PY) -m benchmarks.table

# colcon in a venv of its own, for tests/ros/test_packaging_ros.py's colcon build (skipped without it).
colcon-venv: .venv-colcon/bin/colcon
.venv-colcon/bin/colcon: requirements-dev.txt
	$(PYTHON) -m venv .venv-colcon
	.venv-colcon/bin/pip install --quiet -r requirements-dev.txt
	touch $@

demo: install
	bash scripts/with_env.sh $(PY) -m scripts.demo $(DEMO_ARGS)

supervisor: install
	bash scripts/with_env.sh $(VENV)/lib/ctrlz_ros/supervisor

clean:
	rm -rf $(VENV) .venv-colcon build */build */*.egg-info .pytest_cache

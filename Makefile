# vtube: `make demo` and `make test` set everything up in .venv first (idempotent).
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.vtube-installed
PACKAGES := src/vtube_msgs_py src/vtube_agent src/vtube_planning src/vtube_tube_server src/vtube_sim \
	src/vtube_analysis src/vtube_baselines src/vtube_bringup
DEMO_OUT ?= runs/demo
# Five agent nodes per process: on 2 cores, 20 agent processes saturate the CPU and the run
# is no longer safe (README, Speed). Use DEMO_FLAGS= for one process per agent.
DEMO_FLAGS ?= --agents-per-process 5
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

.PHONY: setup demo test quick lint bench bench-graph bench-flight campaign clean

setup: $(STAMP)

$(STAMP): requirements.txt $(foreach p,$(PACKAGES),$(p)/setup.py $(p)/package.xml)
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps "pyrvo>=0.4.3"
	$(PY) -m pip install --quiet --no-deps $(foreach p,$(PACKAGES),-e $(p))
	touch $(STAMP)

# A previous demo run is kept, renamed with its time, never overwritten.
demo: setup
	@if [ -e $(DEMO_OUT) ]; then mv $(DEMO_OUT) $(DEMO_OUT).$$(date -r $(DEMO_OUT) +%Y%m%d-%H%M%S); fi
	$(VENV)/bin/vtube-launch config/paper_sim_park.yaml --out $(DEMO_OUT) $(DEMO_FLAGS)
	@echo "bag: $(DEMO_OUT)/bag  summary: $(DEMO_OUT)/summary.json  figures: $(DEMO_OUT)/snapshots.png $(DEMO_OUT)/distances.png"

# Two workers: most of the suite is batch flights (one core each) and live flights on the
# sim clock, which fly the same however loaded the machine is.
test: setup
	$(PY) -m pytest -q -n 2 --dist loadgroup

# A developer's loop: every test not marked live (ROS 2 nodes talking DDS) or slow (over
# about 10 s). `make test` runs them all.
quick: setup
	$(PY) -m pytest -q -n 2 --dist loadgroup -m "not live and not slow"

# ruff over src and test; mypy over every package (configuration in pyproject.toml).
lint: setup
	$(VENV)/bin/ruff check src test
	$(VENV)/bin/mypy $(foreach p,$(PACKAGES),$(p)/$(notdir $(p)))

bench: setup
	$(PY) test/bench/bench_core.py

bench-graph: setup
	$(PY) test/bench/bench_graph.py

bench-flight: setup
	$(PY) test/bench/bench_flight.py

campaign: setup
	$(VENV)/bin/vtube-campaign --out runs/campaign

clean:
	rm -rf build install log .pytest_cache

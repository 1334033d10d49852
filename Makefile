# Entry points; the work is done by the scripts in scripts/ (all tools run from .venv).
#   make setup   ROS packages, .venv, Python deps, catkin workspace (idempotent, fast when done)
#   make test    Python 3.8 check + pytest (scripts/run_tests.sh)
#   make test-fast  Python 3.8 check + the core tests that are not slow (-m "core and not slow")
#   make py38    the Python 3.8 check only
#   make demo    the simulated two-robot mission through the ROS graph, writing into $(OUT)
#   make plan-demo  plan and check one transport offline (no ROS), writing into $(OUT)
#   make chaos   faults injected into the running sim graph, one fresh graph per case, measured
#                against SPEC 9; writes $(CHAOS_OUT) and the JSON beside it (about 15 min).
#                CHAOS_CASES="kill_tracker startup" picks cases (--list names them);
#                CHAOS_REPEAT=N launches for the start-up case (default 5)
#   make soak    SOAK_MISSIONS (default 4) simulated missions through the whole graph, one
#                after another: success, safety events, planner latency, loop timing, peak
#                memory per node, nothing left running; writes results/soak.md (~2 min each)
#   make clean   remove the catkin build and devel spaces
SHELL := /bin/bash
OUT ?= out/demo
CHAOS_OUT ?= results/chaos.md
CHAOS_REPEAT ?= 5
CHAOS_CASES ?=
SOAK_MISSIONS ?= 4

.PHONY: setup demo plan-demo chaos soak test test-fast py38 clean

setup:
	scripts/setup.sh

demo: setup
	scripts/demo.sh --out $(OUT)

plan-demo: setup
	.venv/bin/python3 -m cqtd.demo --out $(OUT)

chaos: setup
	source catkin_ws/devel/setup.bash && .venv/bin/python3 -m cqtd_ros1.chaos --out $(CHAOS_OUT) \
	  --repeat $(CHAOS_REPEAT) $(if $(CHAOS_CASES),--cases $(CHAOS_CASES))

soak: setup
	source catkin_ws/devel/setup.bash && .venv/bin/python3 -m cqtd_ros1.soak \
	  --missions $(SOAK_MISSIONS) --out results/soak.md

test: setup
	scripts/run_tests.sh

test-fast: setup
	scripts/run_tests.sh -m "core and not slow" -n 2 --dist loadscope

py38: setup
	scripts/check_py38.sh

clean:
	rm -rf catkin_ws/build catkin_ws/devel

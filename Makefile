# Entry points; the work is done by the scripts in scripts/ (all tools run from .venv).
#   make setup   ROS packages, .venv, Python deps, catkin workspace (idempotent, fast when done)
#   make test    Python 3.8 check + pytest (scripts/run_tests.sh)
#   make py38    the Python 3.8 check only
#   make demo    the simulated two-robot mission through the ROS graph, writing into $(OUT)
#   make plan-demo  plan and check one transport offline (no ROS), writing into $(OUT)
#   make clean   remove the catkin build and devel spaces
SHELL := /bin/bash
OUT ?= out/demo

.PHONY: setup demo plan-demo test py38 clean

setup:
	scripts/setup.sh

demo: setup
	scripts/demo.sh --out $(OUT)

plan-demo: setup
	.venv/bin/python3 -m cqtd.demo --out $(OUT)

test: setup
	scripts/run_tests.sh

py38: setup
	scripts/check_py38.sh

clean:
	rm -rf catkin_ws/build catkin_ws/devel

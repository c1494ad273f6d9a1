# S2L-SLAM: `make demo` runs the main job, `make test` the tests. Both set the venv up first.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
# DDS must never leave loopback.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export VIRTUAL_ENV := $(CURDIR)/$(VENV)

INTERFACES := tf2_msgs_fallback s2l_interfaces
CMAKE_FLAGS = -DCMAKE_PREFIX_PATH=$(VIRTUAL_ENV) -DCMAKE_INSTALL_PREFIX=$(VIRTUAL_ENV) \
	-DPython3_EXECUTABLE=$(VIRTUAL_ENV)/bin/python -DBUILD_TESTING=OFF

.PHONY: setup test demo bench clean
setup: $(VENV)/.stamp-editable

$(VENV)/.stamp-requirements: requirements.txt requirements-core.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -r requirements.txt
	touch $@

# tf2_msgs comes with a full ROS 2 install; only the PyPI wheels lack it.
$(VENV)/.stamp-tf2_msgs_fallback: $(VENV)/.stamp-requirements $(wildcard tf2_msgs_fallback/* tf2_msgs_fallback/msg/*) cmake/fix_wheel_python_includes.cmake
	mkdir -p build
	if ! $(BIN)/python -c "import tf2_msgs.msg" 2>/dev/null || [ -f $(VENV)/share/tf2_msgs/package.xml ]; then \
		cmake -S tf2_msgs_fallback -B build/tf2_msgs_fallback $(CMAKE_FLAGS) >build/tf2_msgs_fallback.log 2>&1 \
		&& cmake --build build/tf2_msgs_fallback -j2 >>build/tf2_msgs_fallback.log 2>&1 \
		&& cmake --install build/tf2_msgs_fallback >>build/tf2_msgs_fallback.log 2>&1 \
		|| { tail -30 build/tf2_msgs_fallback.log; exit 1; }; fi
	touch $@

$(VENV)/.stamp-s2l_interfaces: $(VENV)/.stamp-tf2_msgs_fallback $(wildcard s2l_interfaces/* s2l_interfaces/msg/*) cmake/fix_wheel_python_includes.cmake
	mkdir -p build
	cmake -S s2l_interfaces -B build/s2l_interfaces $(CMAKE_FLAGS) >build/s2l_interfaces.log 2>&1 \
		&& cmake --build build/s2l_interfaces -j2 >>build/s2l_interfaces.log 2>&1 \
		&& cmake --install build/s2l_interfaces >>build/s2l_interfaces.log 2>&1 \
		|| { tail -30 build/s2l_interfaces.log; exit 1; }
	touch $@

$(VENV)/.stamp-editable: $(VENV)/.stamp-s2l_interfaces setup.py setup.cfg
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	touch $@

# pytest exits 5 when it collected no test: that is a failure here, not a pass.
test: setup
	$(BIN)/python -m pytest -q; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: no tests were collected" >&2; exit 1; fi; exit $$rc

demo: setup
	$(BIN)/s2l demo --out out/demo

bench: setup
	$(BIN)/s2l bench --json out/bench.json

clean:
	rm -rf build out

# The two commands of the README:
#   make demo   set up (venv + dependencies) and run the main job on the embedded default
#   make test   set up and run all tests
PY ?= python3
VENV ?= .venv
BIN = $(VENV)/bin
STAMP = $(VENV)/.installed

.PHONY: setup demo test bench clean

$(STAMP): setup.py package.xml handtrack_ros/core/_fastframe.c
	@command -v gcc >/dev/null || { [ "$$(id -u)" = 0 ] && \
	    DEBIAN_FRONTEND=noninteractive apt-get update -q && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -q gcc python3-dev; } || \
	    echo 'no C compiler: the per-frame kernels will run in pure Python'
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[ros,test]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST $(BIN)/handtrack-demo

test: $(STAMP)
	HANDTRACK_FULL_SUITE=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST $(BIN)/python -m pytest -q test; \
	rc=$$?; if [ $$rc -eq 5 ]; then echo 'pytest collected no tests: failing'; exit 1; fi; exit $$rc

bench: $(STAMP)
	$(BIN)/handtrack-bench-core
	$(BIN)/handtrack-bench-live

clean:
	rm -rf $(VENV) build install log

PY ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: demo demo-direct test bench clean

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PY) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	$(VENV)/bin/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

# the whole system: hil sim + hil controller as separate processes over CAN and LCM in a
# private network namespace, stand -> walk in place -> 30 Ns lateral push -> stop
demo: $(STAMP)
	$(VENV)/bin/hil run --clock lockstep --plot demo_hil_fig8.png --json

# the control core with MuJoCo in-process: 20 steps of 0.2 m with sensor noise
demo-direct: $(STAMP)
	$(VENV)/bin/hil scenario walk --steps 20 --step-length 0.2 --noise-scale 1 --plot demo_walk.png --json

test: $(STAMP)
	$(VENV)/bin/python -m pytest

bench: $(STAMP)
	$(VENV)/bin/python bench/bench_core.py --ticks 10000

clean:
	rm -rf $(VENV) *.egg-info

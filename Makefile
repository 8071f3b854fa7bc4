# quadtrack: every target sets up .venv itself, so a fresh machine needs only python3 and make.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: all venv test demo bench clean

all: test

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check --upgrade pip
	$(PY) -m pip install -q --disable-pip-version-check -e '.[test]'
	$(PY) -c "import sitl.dynamics_kernel as d, autopilot.estimation.ekf_kernels as e, autopilot.vision.moments_kernel as m, autopilot.control.kernels as c, autopilot.vision.weights_kernel as w, sitl.arrow_kernel as a, autopilot.estimation.fuse_kernel as f, sitl.tick_kernel as t, autopilot.estimation.frenet_kernel as r, sitl.frame_kernel as k, autopilot.vision.blob_kernel as b; d.warm(); e.enable(); m.warm(); c.enable(); w.warm(); a.warm(); f.warm(); t.enable(); r.enable(); k.enable(); b.enable()"  # numba caches
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q tests

demo: $(STAMP)
	$(VENV)/bin/quad-gcs run --trajectory figure8 --speed 1.0 --altitude 1.0 --wind 0.45,0.15 --duration 60

bench: $(STAMP)
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info runs .pytest_cache

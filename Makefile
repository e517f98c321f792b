# Turntable SfM: `make demo` and `make test` are all a fresh machine needs.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Tall, skinny matrix products are many times slower with multi-threaded OpenBLAS on this 2-core
# machine (measured in the model and the engine); the tests, the demo and the benchmarks run it
# single-threaded.
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: venv browser demo test bench docs-check clean

venv: $(STAMP)

$(STAMP): setup.cfg pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The report test drives Debian's headless Chromium; install it where missing (root, Debian). Where it
# cannot be installed the browser test skips with a message.
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  echo "installing Debian's chromium for the report test"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	  || echo "could not install chromium: the browser test will skip"; }

# The whole product on simulated data: a dot-grid sequence is calibrated, then a textured sphere seen by
# the same camera is scanned with that calibration; both reports land under demo/.
DEMO := demo
BIN := $(VENV)/bin
demo: venv
	rm -rf $(DEMO) && mkdir -p $(DEMO)
	$(BIN)/turntable-sim grid --preset szeliski93-calib --out $(DEMO)/grid
	$(BIN)/calibrate-camera $(DEMO)/grid --grid 7x7 --pitch 19mm --out $(DEMO)/calib.json \
	  --opencv-yaml $(DEMO)/calib.yaml --truth $(DEMO)/grid/truth.json --report $(DEMO)/calibration-report
	$(BIN)/turntable-sim object --preset textured-sphere --f 1536 --tilt 117.9 --distance 1508.76 \
	  --size 200 --frames 72 --out $(DEMO)/object
	$(BIN)/turntable-scan $(DEMO)/object --out $(DEMO)/scan --calibration $(DEMO)/calib.json \
	  --tracker monotonicity --truth $(DEMO)/object/truth.json --report $(DEMO)/scan-report
	@echo
	@echo "demo done: open $(DEMO)/calibration-report/report.html and $(DEMO)/scan-report/report.html"
	@echo "calibration: $(DEMO)/calib.json ($(DEMO)/calib.yaml for OpenCV); scan: $(DEMO)/scan/"

test: venv browser
	$(PY) -m pytest -q

bench: venv
	$(PY) -m pip install --quiet -e '.[bench]' || echo "could not install pycolmap: its comparison will skip"
	$(PY) bench/engine.py

# The tables in docs/ that a bench writes are fenced by <!-- docs-check: COMMAND --> ... <!-- /docs-check -->:
# re-run the cheap ones (a few minutes) and list every figure that moved. Not part of `make test`;
# `$(PY) bench/docs_check.py --slow` re-runs the slow ones too.
docs-check: venv
	$(PY) bench/docs_check.py

clean:
	rm -rf $(VENV) build *.egg-info

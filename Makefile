# One virtual environment per clone, created by the first target that needs it.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(shell cat setup.py | cksum | cut -d' ' -f1)
OUT ?= out

.PHONY: venv demo test bench lint bags check-bags clean

venv: $(STAMP)

$(STAMP): setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[all]'
	touch $@

# Main job: estimate the base on the bundled walking bag and score it against ground truth.
demo: venv
	mkdir -p $(OUT)
	rm -rf $(OUT)/walk_estimate
	$(VENV)/bin/humanoid-estimator replay bags/walk --config config/talos.yaml \
	    --estimator ins --out $(OUT)/walk_estimate --report $(OUT)/walk_report.json \
	    --plot $(OUT)/walk.png

test: venv
	OPENBLAS_NUM_THREADS=1 $(PY) -m pytest -q test

bench: venv
	OPENBLAS_NUM_THREADS=1 $(VENV)/bin/humanoid-estimator bench --out $(OUT)/bench.json

# Regenerate the committed sample bags (fixed seeds; identical bytes on the same machine).
bags: venv
	rm -rf bags/walk bags/sway
	$(VENV)/bin/humanoid-estimator-sim walk --seed 1 --out bags/walk
	$(VENV)/bin/humanoid-estimator-sim sway --seed 2 --out bags/sway

check-bags: venv
	$(VENV)/bin/humanoid-estimator-sim walk --seed 1 --out bags/walk --check
	$(VENV)/bin/humanoid-estimator-sim sway --seed 2 --out bags/sway --check

lint: venv
	$(VENV)/bin/ruff check humanoid_estimator test

clean:
	rm -rf $(VENV) $(OUT) build install log *.egg-info

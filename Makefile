# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Every extra that the demo and the tests use.
EXTRAS := dev,pusht,fast

.PHONY: install demo test results-pusht results-pusht-pixels bench report clean

$(STAMP): pyproject.toml Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $(STAMP)

install: $(STAMP)

# The main job: GPI on PushT (state), Diffusion Policy's protocol, on the embedded demos.
demo: $(STAMP)
	$(VENV)/bin/gpi example2d --out out/example2d
	$(VENV)/bin/gpi eval pusht --obs state --protocol dp --out out/pusht_dp/results.json

# The numbers in README and docs/results.md (about 15 minutes on 2 cores).
results-pusht: $(STAMP)
	$(VENV)/bin/gpi eval pusht --protocol dp --out results/pusht_state_dp.json --quiet
	$(VENV)/bin/gpi eval pusht --protocol heldout --out results/pusht_state_heldout.json --quiet
	$(VENV)/bin/gpi eval pusht --protocol paper --out results/pusht_state_paper.json --quiet
	$(MAKE) report

# PushT from pixels through the segmentation encoder (about 15 minutes).
results-pusht-pixels: $(STAMP)
	$(VENV)/bin/gpi eval pusht --obs pixels --encoder segment --protocol dp \
	  --out results/pusht_pixels_segment_dp.json --quiet
	$(VENV)/bin/gpi eval pusht --obs pixels --encoder segment --protocol heldout \
	  --out results/pusht_pixels_segment_heldout.json --quiet
	$(MAKE) report

# Latency and memory per search backend (about 1 minute).
bench: $(STAMP)
	$(VENV)/bin/gpi bench latency --json results/bench_latency.json --calls 100
	$(MAKE) report

report: $(STAMP)
	$(VENV)/bin/gpi report results/pusht_state_dp.json results/pusht_state_heldout.json \
	  results/pusht_state_paper.json results/pusht_pixels_segment_dp.json \
	  results/pusht_pixels_segment_heldout.json --bench results/bench_latency.json \
	  --out docs/results.md --readme README.md

test: $(STAMP)
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis

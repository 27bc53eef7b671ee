# omotion: two commands from a fresh clone: `make demo` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DATA ?= ../shared/data
DEMO_OUT ?= demo_out

.PHONY: demo test bench lint system-deps clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# Debian packages the report tests use (headless Chromium, poppler's pdftotext/pdftoppm).
system-deps:
	@if ! command -v chromium >/dev/null || ! command -v pdftoppm >/dev/null; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium poppler-utils fonts-dejavu-core >/dev/null; \
	  else echo "note: chromium/poppler-utils missing and cannot apt-get; browser tests will skip" >&2; fi; \
	fi

demo: $(STAMP)
	$(VENV)/bin/omotion simulate --motion knee-flexion --duration 60 --seed 1 -o $(DEMO_OUT)/raw --overwrite
	$(VENV)/bin/omotion ingest $(DEMO_OUT)/raw/*.txt -o $(DEMO_OUT)/sessions --overwrite
	$(VENV)/bin/omotion info $(DEMO_OUT)/sessions/*.mcap
	$(VENV)/bin/omotion simulate --motion figure8 --seed 1 -o $(DEMO_OUT)/sweep --overwrite
	$(VENV)/bin/omotion run $(DEMO_OUT)/raw/*.txt --sweep $(DEMO_OUT)/sweep/*.txt -o $(DEMO_OUT)/run --overwrite

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks

test: $(STAMP) system-deps lint
	$(VENV)/bin/python -m pytest -n 2 -q

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/run_all.py --data $(DATA)

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache .ruff_cache

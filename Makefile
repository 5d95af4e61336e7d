VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= demo_out

.PHONY: demo test lint bench clean setup

TRAIN_STAMP := $(VENV)/.installed-train

$(STAMP): pyproject.toml scripts/setup.sh
	VENV=$(VENV) bash scripts/setup.sh

# the tests also train a tiny YOLO detector: torch + ultralytics (the `train` extra, several GB, local wheels),
# and run scenes on a simulated Ray cluster (the `distributed` extra)
$(TRAIN_STAMP): $(STAMP)
	VENV=$(VENV) EXTRAS=dev,pyrender,distributed,train bash scripts/setup.sh
	touch $(TRAIN_STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/twinspect demo --out $(OUT)

test: $(STAMP) $(TRAIN_STAMP)
	$(VENV)/bin/ruff check src tests
	$(VENV)/bin/mypy
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(VENV)/bin/twinspect bench render --json

clean:
	rm -rf $(OUT) .pytest_cache build

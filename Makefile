# Two entry points on a fresh machine (each creates .venv on first use):
#   make demo   runs the main job on a small default configuration (CPU is fine)
#   make test   runs the test suite on the CPU
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
OUT ?= out
export JAX_PLATFORMS ?= cpu

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $@

.PHONY: install demo test clean
install: $(VENV)/.installed

demo: $(VENV)/.installed
	$(PY) experiments/make_scenes.py --split=val --num=5 --seed=0 --out=$(OUT)/scenes/val --overwrite
	$(PY) experiments/eval_objectnav.py --agent=fbe --split=val --scenes=$(OUT)/scenes/val \
		--episodes=20 --res=64x64 --batch=20 --segmenter=oracle --out=$(OUT)/eval/fbe --overwrite

# Two workers (CI has 2 cores), each taking whole test files so that module fixtures compile
# once, the slowest files first (tests/conftest.py): about 15 min on the 2 cores of the
# development machine.
test: $(VENV)/.installed
	$(PY) -m pytest -q -p no:cacheprovider -n 2 --dist loadfile --no-loadscope-reorder

clean:
	rm -rf $(OUT)

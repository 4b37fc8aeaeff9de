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

# The demo: 2 hard val houses, and the paper's agent (`ecl` from the checkpoints in demo/, trained
# on an H100: RESULTS.md section 5) beside `fbe_paper` on the same 4 episodes (one episode
# file), with the persistent segmenter, then their paired table (compare.py); each run writes its
# results, episode_0.gif and trajectories.png. About 3 minutes on 2 CPU cores.
DEMO_SCENES := $(OUT)/scenes/hard_val
DEMO_EVAL := --split=val --scenes=$(DEMO_SCENES) --episodes=4 --episode-file=$(DEMO_SCENES)/episodes_4.npz \
	--res=64x64 --batch=4 --max-steps=250 --segmenter=persistent --overwrite
demo: $(VENV)/.installed
	$(PY) experiments/make_scenes.py --preset=hard --split=val --num=2 --seed=0 --out=$(DEMO_SCENES) --no-previews --overwrite
	$(PY) experiments/eval_objectnav.py --agent=fbe_paper $(DEMO_EVAL) --out=$(OUT)/eval/fbe_paper
	$(PY) experiments/eval_objectnav.py --agent=ecl --agent-option=checkpoint=demo/ecl_objectnav \
		--agent-option=explorer=demo/ecl_explorer $(DEMO_EVAL) --out=$(OUT)/eval/ecl
	$(PY) experiments/compare.py $(OUT)/eval/fbe_paper $(OUT)/eval/ecl

# Two workers (CI has 2 cores), each taking whole test files so that module fixtures compile
# once, the slowest files first (tests/conftest.py): about 15 min on the 2 cores of the
# development machine.
test: $(VENV)/.installed
	$(PY) -m pytest -q -p no:cacheprovider -n 2 --dist loadfile --no-loadscope-reorder

clean:
	rm -rf $(OUT)

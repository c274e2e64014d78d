# rnbf: set-up, demo, tests and benchmarks. Everything runs inside .venv, created here.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
# The CPU build of torch lies on this machine's disk; pip would otherwise pull a multi-GB CUDA build.
# Override to pick another build, e.g. make setup TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu126"
# Default: the wheel in /opt/wheels when present, else the CPU index.
TORCH_WHEEL := $(firstword $(wildcard /opt/wheels/torch-2.13.0+cpu-*.whl))
TORCH_SPEC ?= $(if $(TORCH_WHEEL),$(TORCH_WHEEL),torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu)
DEMO_OUT ?= demo-out
# Optional extras for make setup, e.g. make setup EXTRAS="ray view". make test installs those its tests need.
EXTRAS ?=
TEST_EXTRAS := ray view
empty :=
space := $(empty) $(empty)
comma := ,
extras = $(subst $(space),$(comma),$(strip $(1)))

.PHONY: setup demo test lint format bench bench-memory bench-sweep bench-rerun bench-floor results eval accuracy accuracy-full sim fixtures clean

$(VENV)/.installed: pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(TORCH_SPEC)
	$(PY) -m pip install -q -e '.[test]'
	@$(MAKE) --no-print-directory sysdeps
	@touch $@

setup: $(VENV)/.installed
	@if [ -n "$(strip $(EXTRAS))" ]; then $(PY) -m pip install -q -e '.[$(call extras,$(EXTRAS))]'; fi

# The optional extras' tests run under make test (and fail there, never skip, if an extra is missing).
$(VENV)/.test-extras: $(VENV)/.installed
	$(PY) -m pip install -q -e '.[$(call extras,$(TEST_EXTRAS))]'
	@touch $@

# open3d needs libusb-1.0 at import time. Install it when root; otherwise say how.
.PHONY: sysdeps
sysdeps:
	@if ! $(PY) -c "import open3d" >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "open3d cannot import: installing libusb-1.0-0 with apt-get"; \
	    (apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -q >/dev/null && apt-get install -y -q libusb-1.0-0 >/dev/null)); \
	  else \
	    echo "open3d cannot import (missing libusb-1.0). Run: sudo apt-get install -y libusb-1.0-0"; exit 1; \
	  fi; \
	fi
	@$(PY) -c "import open3d" || { echo "open3d still cannot import; see the message above"; exit 1; }

demo: setup
	bash scripts/demo.sh $(DEMO_OUT)

# The linter first (ruff, configured in pyproject.toml), then the suite.
# pytest exits 5 when it collects no tests: that is a failure here, never a silent pass.
# The suite runs on one xdist worker per core (at most TEST_WORKERS), one torch thread each
# (tests/conftest.py): on 2 cores, two one-thread processes do 1.7x the training updates of one
# two-thread process.
# Modules with a costly module fixture stay on one worker (--dist loadgroup), in the order tests/conftest.py
# sets (--no-loadscope-reorder: xdist would otherwise put the groups first). TEST_WORKERS=0: one process.
TEST_WORKERS ?= 4
test: setup lint $(VENV)/.test-extras
	@RNBF_REQUIRE_EXTRAS=1 $(PY) -m pytest -q $(if $(filter 0,$(TEST_WORKERS)),,-n auto --maxprocesses $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder) tests; rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests"; fi; exit $$rc

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(PY) scripts/check_layers.py

# Reformat in place with ruff's formatter (`make lint` checks that nothing is left to reformat).
format: setup
	$(VENV)/bin/ruff format .

fixtures: setup
	$(PY) fixtures/make_fixtures.py fixtures

bench: setup
	$(PY) benchmarks/bench.py

# Peak memory of a 3,000-update run over 7-Scenes looped 10 times, keyframe store bounded (~25 min).
bench-memory: setup
	$(PY) benchmarks/memory.py

# The sweep runner: the same 4-cell sweeps at --jobs 1 and --jobs 2 (~13 min): the tests' tiny
# cells three times each, the fixture's test config once. Writes docs/bench/sweep.json.
bench-sweep: setup
	$(PY) benchmarks/sweep.py --sweeps tiny --repeat 3
	$(PY) benchmarks/sweep.py --sweeps fixture --repeat 1

# What a live Rerun recording costs rnbf train on the demo config (needs EXTRAS=view; ~15 min).
bench-rerun: setup
	$(PY) benchmarks/rerun_overhead.py --repeat 5

# Replica office0 along its first 300 poses with D435-like noise (half resolution, 600x340):
# Huber (delta 0.05) and L1 with floor segmentation, 3 seeds each, simulated 10 Hz, plus TSDF;
# every neural run from the paper's exact settings (compare-losses' default --preset bare).
REPLICA ?= ../shared/data/replica-office0
EVAL_WORK ?= eval-work
eval: setup
	$(VENV)/bin/rnbf render $(REPLICA)/mesh.ply $(EVAL_WORK)/replica_d435 --poses $(REPLICA)/traj.txt \
	  --first 300 --scale 0.5 --noise d435 --seed 0 --force
	$(VENV)/bin/rnbf compare-losses $(EVAL_WORK)/replica_d435 --gt $(REPLICA)/mesh.ply \
	  --work $(EVAL_WORK)/sweep --report docs/eval --deltas 0.05 --floor on --seeds "0 1 2" --tsdf \
	  --jobs 1 --set train.snapshot_every_s=2 --over-time
	$(PY) benchmarks/results_page.py --record eval --command "make eval"

# The presets on three Replica office0 camera paths (full resolution, D435 noise: poses 0-299, 0-999
# at every 3rd, and the `tour` loop) at the simulated 30 Hz (about 300 updates), beside the TSDF, and
# the 7-Scenes surface residual on held-out frames; two trainings at a time on one thread each.
# accuracy-full adds 10 and 100 Hz (100 and 1000 updates), over an hour on 2 cores. Complete runs
# of the same recipe are kept (a rerun re-scores). Writes docs/accuracy and its section of
# BENCHMARKS.md.
accuracy: setup
	$(PY) benchmarks/accuracy.py

accuracy-full: setup
	$(PY) benchmarks/accuracy.py --rates "10 30 100" --floor-presets "paper fast"

# The closed loop of Table I on every scenario in scenarios/ (replica-office0 reads ../shared/data),
# two trials at a time, on the preset users train on a CPU (`fast`), each map's update landing
# one update-time after it began, above the median these trials measure (the reports give it):
# rnbf 200 ms, isdf 300 ms, the TSDF (2 cm, up to 0.8 s an update here) 1 s. The default barrier
# (auto: seen on the maps, body on the true SDF): rnbf and isdf 5 trials each, parametric and
# nominal once (they do not depend on the seed), the TSDF once (its updates make a trial
# minutes long); the paper's point barrier and the authors' loop: rnbf, isdf and parametric once
# each, at 300 ms. A refused scenario is a row of its own (exit 6 from a campaign with one is no
# error here). About 40 min on a 2-core AMD EPYC (Zen 5). Rerunning resumes; docs/sim gets the
# reports.
SIM_WORK ?= sim-work
SIM_SCENARIOS := $(sort $(wildcard scenarios/*.yaml))
SIM_RUN = $(VENV)/bin/rnbf simulate $(SIM_SCENARIOS) --jobs 2 --preset fast
SIM_OK = rc=$$?; [ $$rc -eq 0 ] || [ $$rc -eq 6 ]
sim: setup
	$(SIM_RUN) --out $(SIM_WORK)/auto --method rnbf,parametric,nominal --trials 5 --latency-ms 200; $(SIM_OK)
	$(SIM_RUN) --out $(SIM_WORK)/isdf --method isdf --trials 5 --latency-ms 300; $(SIM_OK)
	$(SIM_RUN) --out $(SIM_WORK)/tsdf --method tsdf --trials 1 --latency-ms 1000; $(SIM_OK)
	$(SIM_RUN) --out $(SIM_WORK)/point --method rnbf,isdf,parametric --trials 1 --barrier point --latency-ms 300; $(SIM_OK)
	$(SIM_RUN) --out $(SIM_WORK)/rnbf-code --method rnbf,isdf,parametric --trials 1 --barrier rnbf-code --latency-ms 300; $(SIM_OK)
	$(PY) scripts/publish_sim.py $(SIM_WORK)/auto docs/sim
	for b in isdf tsdf point rnbf-code; do $(PY) scripts/publish_sim.py $(SIM_WORK)/$$b docs/sim/$$b || exit 1; done
	$(PY) benchmarks/results_page.py --record sim --command "make sim"

# The floor segmenters against the meshes' floor faces: the fixture and Replica office0 (~2 min).
bench-floor: setup
	$(PY) benchmarks/floor.py

# BENCHMARKS.md rewritten from the result files, without measuring anything.
results: setup
	$(PY) benchmarks/results_page.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache

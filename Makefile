# doorkit — two commands do everything on a fresh machine: `make run` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DOORKIT_DATA ?= ../shared/data/doordetect
export DOORKIT_DATA

.PHONY: run test bench bench-render eval eval-realistic eval-nomap fit-box-ranking trials fuzz attack docker-test system-deps test-system-deps deps clean

# System libraries: open3d needs libusb-1.0, libgomp and the GL/EGL loaders; MuJoCo's offscreen frames (MUJOCO_GL=egl)
# need libopengl0 and Mesa's EGL vendor library and llvmpipe driver (libegl-mesa0, libgl1-mesa-dri); installed with apt when absent.
system-deps:
	@bash scripts/system_deps.sh runtime

# Browser and database servers for the test suite (chromium, PostgreSQL binaries).
test-system-deps:
	@bash scripts/system_deps.sh test

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip wheel setuptools
	# torch pinned first: the CPU wheel on this machine's disk, never a CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

deps: system-deps $(STAMP)

run: deps
	$(VENV)/bin/doorkit serve --demo

# the run ends with the skip list (tests/conftest.py); .ci/run checks it against .ci/expected_skips.txt
test: deps test-system-deps
	$(PY) -m pytest -q

bench: deps
	$(VENV)/bin/doorkit bench --json
	$(VENV)/bin/doorkit bench --detector learned --json
	$(VENV)/bin/doorkit bench-plan --n 200 --json
	$(PY) -m app.bench_load
	$(PY) -m app.viz.bench --json
	$(PY) -m app.bench_recording --json
	$(PY) scripts/bench_render.py

# a 1280x720 perception capture (three frames, d435i-realistic) from MuJoCo's offscreen renderer beside the
# ray caster's; target <= 0.5 s on the CPU (issue 29; docs/trials.md). Exit code 1 when the median misses it.
bench-render: deps
	$(PY) scripts/bench_render.py

eval: deps
	$(VENV)/bin/doorkit eval --n 10000 --seed 0 --workers 2 --out results/eval

# the same doors under the RealSense-faithful sensor model, and without a map (docs/evaluation.md)
eval-realistic: deps
	$(VENV)/bin/doorkit eval --n 10000 --seed 0 --workers 2 --sensor d435i-realistic --out results/eval_realistic

eval-nomap: deps
	$(VENV)/bin/doorkit eval --n 300 --seed 30000 --workers 2 --no-map --methods refined --sensor d435i-realistic \
		--distance 0.3 1.5 --handle-types lever knob pull_bar push_bar flush --out results/eval_nomap

# refit the no-map box ranking's logistic coefficients (prints them for RankConfig; docs/perception.md)
fit-box-ranking: deps
	$(VENV)/bin/python scripts/fit_box_ranking.py --n 60 --seed 7000 --n-check 30

# door opening in physics: 200 doors x (perception, prior), paired (docs/trials.md); not part of `make test`
trials: deps
	$(VENV)/bin/doorkit trials --n 200 --seed 0 --modes perception,prior --workers 2 --json --out results/trials

# schemathesis, FUZZ_CASES per API operation and generation mode on both backends (make test runs 10):
# 1000 is ~225,000 cases, 1-2 h on 2 cores; a fresh seed each run, printed (replay: FUZZ_SEED=S)
FUZZ_CASES ?= 1000
fuzz: deps test-system-deps
	$(PY) -m pytest -q tests/app/test_api_fuzz.py --fuzz-cases $(FUZZ_CASES) $(if $(FUZZ_SEED),--fuzz-seed $(FUZZ_SEED))

# issue 25's table at full size against a live `doorkit serve --demo` it starts on 127.0.0.1 (token set): per row
# status, response bytes, seconds, peak RSS above resting, temp disk; not part of make test (docs/api.md#limits)
attack: deps
	$(PY) -m app.attack --json results/attack.json
	# an in-range plan at every setting's finest beside a normal one, in the service's planner processes
	$(PY) scripts/bench_plan_pool.py --processes 2 --limit 20

# Not part of make test: builds docker/ with podman (base image by debootstrap, PostgreSQL, the app),
# runs both and smoke-tests them from the host; needs root. See docs/containers.md.
docker-test: deps
	bash scripts/docker_test.sh

clean:
	rm -rf $(VENV) build *.egg-info

# make demo: the main job (column collapse in every installed engine + comparison report)
# make test: the test suite (installs what it needs first)
PY ?= python3
DEMO ?= demo
JOBS ?= $(shell nproc 2>/dev/null || echo 2)
# the demo runs YADE's C++-only model (about 5x faster; its declared differences are in every
# result.json and the report): YADE_MODEL=exact for the term-by-term model comparisons default to
YADE_MODEL ?= native
# packings in rounds until the engines' headline verdicts against the reference settle, at most 5 per
# engine (4.0 min on this project's 2-core machine, installs done); DEMO_SEEDS=auto runs up to 12 (README)
DEMO_SEEDS ?= auto:5

.PHONY: setup engines test test-studies test-fast test-nojit lint demo inputs docs docs-long bench study

setup: engines
	$(PY) -m pip install -q -e '.[test,dask]'

# YADE, LIGGGHTS and LAMMPS from Debian's packages, when we are root on Debian/Ubuntu and they are missing
engines:
	@if command -v yade >/dev/null 2>&1 && command -v liggghts >/dev/null 2>&1 && command -v lmp >/dev/null 2>&1; then \
	  echo "yade, liggghts and lmp found"; \
	elif [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then \
	  apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q yade liggghts lammps; \
	else \
	  echo "note: yade/liggghts/lammps missing and not root: their tests will be skipped"; \
	fi

# the suite, on every core (pytest-xdist), a test module's tests on one worker so that its shared
# fixtures (the settled packings) are built once; the studies run as tests are left to test-studies
test: setup
	$(PY) -m pytest -q -ra -m "not study" -n $(JOBS) --dist loadscope --durations=15
	$(MAKE) test-nojit

# the studies run as tests (the `study` marker: every template run to rest, the engines against the
# reference's seed-to-seed spread, the verdicts over 20 packings, YADE's exact law on columns);
# .ci/run runs them after the suite; after `make setup` once
test-studies:
	$(PY) -m pytest -q -ra -m study -n $(JOBS) --dist loadscope

# the inner loop: no YADE, LIGGGHTS or LAMMPS run and no slow physics (tests/conftest.py marks the
# tests that run an engine); after `make setup` once
test-fast:
	$(PY) -m pytest -q -m "not engine and not slow and not study" -p no:cacheprovider -n $(JOBS) --dist loadscope

# pyflakes' and pycodestyle's checks (ruff) and the types of physics, scene and engines (mypy); their
# config is in pyproject.toml; after `make setup` once
lint:
	$(PY) -m ruff check toolkit tests benchmarks
	$(PY) -m mypy

# the kernels as plain Python: readable, debuggable, and covered by the same oracle tests
test-nojit:
	NUMBA_DISABLE_JIT=1 $(PY) -m pytest -q -m nojit -p no:cacheprovider

demo: setup
	runout new column-collapse $(DEMO)/column-collapse --force
	runout check $(DEMO)/column-collapse/scene.toml
	runout build $(DEMO)/column-collapse/scene.toml -o $(DEMO)/column-collapse/build
	runout run $(DEMO)/column-collapse/scene.toml --engine all --seeds $(DEMO_SEEDS) --jobs $(JOBS) --yade-model $(YADE_MODEL) -o $(DEMO)/column-collapse/runs
	@echo "picture: $(DEMO)/column-collapse/build/scene.png; runs and report: $(DEMO)/column-collapse/runs"

# the committed YADE scripts and LIGGGHTS cases of every shipped scene (a test checks they are current)
inputs: setup
	$(PY) -m toolkit.inputs

# every marked block of README.md and docs/ (<!-- make docs ... -->) remade by rerunning its command
# (--quick studies and benchmarks: tens of minutes on 2 cores; run it on an idle machine, since some
# blocks are timings); `python -m toolkit.docs --check` checks them without running anything
docs: setup
	$(PY) -m toolkit.docs

# the long blocks too (tier: long: the full studies, tens of minutes to an hour on 2 cores)
docs-long: setup
	$(PY) -m toolkit.docs --long

bench: setup
	$(PY) benchmarks/throughput.py

# the dissertation's parameter study (damping, stiffness, dt fraction, friction, surface, particle count)
study: setup
	runout sweep --study dissertation --quick --jobs 2 -o study

# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# Figures go to files, not windows, in every target but the notebooks.
AGG    := MPLBACKEND=Agg

.PHONY: demo live test test-fast lint bench clean notebooks notebooks-build docs experiments experiments-smoke

# (Re)create the virtual environment when it is missing or pyproject.toml changed. The
# installed files are byte-compiled on every core afterwards (compileall -j 0), not one by
# one by pip: the same .pyc files in less time. They matter: with PYTHONDONTWRITEBYTECODE
# set (as on this machine), a process would otherwise compile numpy, scipy and numba anew at
# every start (2-3 s a process here, and the suite starts dozens).
$(STAMP): pyproject.toml
	@if [ ! -x $(PY) ] || ! $(PY) -c "import sys" >/dev/null 2>&1; then \
		rm -rf $(VENV); $(PYTHON) -m venv $(VENV); fi
	$(PY) -m pip install --quiet --no-compile --disable-pip-version-check -e ".[all,dev,docs]"
	$(PY) -m compileall -q -j 0 $(VENV)/lib > /dev/null
	@touch $(STAMP)

demo: $(STAMP)
	$(AGG) $(VENV)/bin/phasefilter demo --out demo-output
	$(AGG) $(VENV)/bin/phasefilter smooth demo-output/session.npz --library demo-output/library.npz \
		-o demo-output/smoothed --force

# The live service without hardware: a simulated LSL motion-capture stream (seeded toy trials,
# a reset marker before each) and `phasefilter serve` on it, recording to live-output/.
live: $(STAMP)
	rm -rf live-output && mkdir live-output
	$(VENV)/bin/phasefilter simulate -o live-output/demos.csv
	$(VENV)/bin/phasefilter train live-output/demos.csv -o live-output/library.npz --trim-onset
	$(VENV)/bin/phasefilter stream --toy --name phasefilter-sim --markers phasefilter-sim-markers & \
	$(VENV)/bin/phasefilter serve --library live-output/library.npz --input lsl:phasefilter-sim \
		--markers phasefilter-sim-markers --record live-output/recording \
		--mcap live-output/beliefs.mcap --duration 16; wait

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# The suite on every core (at most 4 workers; pytest-xdist), one BLAS thread per worker so
# the workers do not fight over the cores.
PARALLEL := -n auto --maxprocesses 4 --dist worksteal
ONE_BLAS := OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1

test: lint
	$(AGG) $(ONE_BLAS) $(PY) -m pytest $(PARALLEL) -m "not experiment"

# The suite without the slow experiment, demo and notebook smoke tests (for quick iterations).
test-fast: $(STAMP)
	$(AGG) $(ONE_BLAS) $(PY) -m pytest $(PARALLEL) -m "not slow"

# The experiment scripts' --quick smoke tests (left out of make test: they test the scripts).
experiments-smoke: $(STAMP)
	$(AGG) $(ONE_BLAS) $(PY) -m pytest $(PARALLEL) -m experiment

bench: $(STAMP)
	$(AGG) $(PY) -m experiments.bench_recognize
	$(AGG) OPENBLAS_NUM_THREADS=1 $(PY) -m experiments.bench_recognize
	$(AGG) $(PY) -m experiments.bench_fit
	$(AGG) OPENBLAS_NUM_THREADS=1 $(PY) -m experiments.bench_fit
	$(AGG) $(PY) -m experiments.bench_kernel
	$(AGG) OPENBLAS_NUM_THREADS=1 $(PY) -m experiments.bench_kernel
	$(AGG) $(PY) -m experiments.bench_serve
	$(AGG) OPENBLAS_NUM_THREADS=1 $(PY) -m experiments.bench_serve

# Open the tutorials in JupyterLab (installs the notebooks extra once).
notebooks: $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check -e ".[notebooks]"
	$(VENV)/bin/jupyter lab notebooks/

# Rebuild the committed .ipynb files (with outputs) from their percent-script sources.
notebooks-build: $(STAMP)
	$(AGG) $(PY) notebooks/build.py

clean:
	rm -rf $(VENV) demo-output live-output .pytest_cache

# The manual: Sphinx, warnings as errors, the tutorials executed (installs the docs extra once).
docs: $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check -e ".[docs]"
	$(AGG) $(PY) -m sphinx -W --keep-going -b html -D nb_execution_mode=force docs docs/_build/html

# Every experiment whose committed table the docs' results and performance pages include,
# in the order of those pages (hours on 2 cores; the NuiSI ones skip without the data).
EXPERIMENTS := calibration "calibration --defaults" latent_onset spike time_warp nuisi \
	"nuisi --authors-only --noise-scale 4" "nuisi --authors-only --noise-time 0" nuisi_mixture \
	task_confidence smoothing reaction_time fig4_screwdriver fig5_handover alpha_samples \
	timing soak soak_live
experiments: experiments-smoke
	@for e in $(EXPERIMENTS); do echo "== python -m experiments.$$e"; \
		$(AGG) $(PY) -m experiments.$$e --n-jobs 2 || exit 1; done
	$(AGG) OPENBLAS_NUM_THREADS=1 $(PY) -m experiments.timing

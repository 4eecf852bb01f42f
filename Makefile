# Two commands for a fresh machine: `make demo` (the main job) and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# CPU wheel first: a bare torch requirement would pull a multi-GB CUDA build. PyPI has no
	# "+cpu" build: a local wheelhouse may (pip's find-links), else PyTorch's CPU index has it.
	$(PY) -m pip install -q torch==2.13.0+cpu 2>/dev/null || \
		$(PY) -m pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) scripts/demo.py

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy  # granular_env/ and agents/, configured in pyproject.toml
	SDL_VIDEODRIVER=dummy SDL_AUDIODRIVER=dummy $(PY) -m pytest -q -n 2 --dist loadfile  # two workers: the machine's two cores

bench: $(STAMP)
	$(PY) scripts/bench.py

clean:
	rm -rf $(VENV) runs

# Two commands for a fresh machine:
#   make quickstart   install everything, then run the main job
#   make test         install everything, then lint, build the docs (strict) and run the test suite
#   make docs         serve the documentation site locally (mkdocs serve)
VENV ?= .venv
PY := $(VENV)/bin/python
# Mesa EGL: headless MuJoCo rendering; chromium: the visualisation page's browser test
APT_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 chromium
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: install system-deps test lint docs docs-check quickstart bench clean

# The environment takes about 7.5 GB (torch 2.14.1 is a CUDA build): say so before pip runs out of space.
$(VENV)/.installed: pyproject.toml
	@free=$$(df -Pk . | awk 'NR==2 {print int($$4 / 1048576)}'); [ "$$free" -ge 8 ] || \
	  echo "warning: $$free GB free on this disk; $(VENV) needs about 7.5 GB" >&2
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.14.1 torchvision==0.29.1
	$(PY) -m pip install -q -e '.[model,sim,dev,ray,calibrate,docs]'
	touch $@

install: system-deps $(VENV)/.installed

# System packages (Debian), installed only when missing.
system-deps:
	@dpkg -s $(APT_PACKAGES) >/dev/null 2>&1 || { \
	  echo "installing $(APT_PACKAGES)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $(APT_PACKAGES) >/dev/null; }

lint: install
	$(PY) -m ruff check src tests benchmarks

# The documentation site (mkdocs.yml, docs/): --strict fails on a broken link, anchor or API reference.
docs-check: install
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir build/site

docs: install
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs serve

test: lint docs-check
	$(PY) -m pytest -q --durations=25

quickstart: install
	$(VENV)/bin/act3d quickstart

bench: install
	$(PY) benchmarks/bench_model.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build/site

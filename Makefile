# colonmatch: `make demo` runs the main job on a generated phantom; `make test` runs the tests.
# Everything installs from nothing: system libraries with apt (as root), Python packages into .venv.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.installed
DEMO_OUT ?= demo_out

# Open3D's wheel needs libusb; the viewer's browser test needs Debian's chromium.
APT_PACKAGES := libusb-1.0-0 chromium

.PHONY: install system-deps demo test test-fast test-slow lint bench clean

install: $(STAMP)

system-deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(STAMP): pyproject.toml constraints.txt | system-deps
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

demo: install
	$(VENV)/bin/colonmatch demo --out $(DEMO_OUT) --overwrite

lint: install
	$(VENV)/bin/ruff check colonmatch tests examples benchmarks

test-fast: install
	$(VENV)/bin/pytest -q -m "not slow"

test: install lint
	$(VENV)/bin/pytest -q -m "not slow" -p no:cacheprovider

test-slow: install
	$(VENV)/bin/pytest -q -m slow -p no:cacheprovider

bench: install
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache

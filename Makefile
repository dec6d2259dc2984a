# Two commands on a fresh machine: `make demo` (the main job on the embedded synthetic default)
# and `make test`. Both create .venv themselves, installing through requirements.lock (public
# PyPI versions, passed as constraints) and taking torch's build from where TORCH= says:
#
#   TORCH=auto (the default)  for a new .venv, one HTTPS request (5 s at most in all, no retry)
#       to PyTorch's CPU index decides: it answers -> the CPU build from that index; it does not
#       -> pip's default index alone (PyPI, or whatever pip's own config points at, such as a
#       local wheel). A .venv that has a torch keeps that build.
#   TORCH=cpu, cu126, cu128, rocmX.Y, ...  always PyTorch's index of that name: a GPU machine
#       runs `make setup TORCH=cu128` once. A TORCH= other than the build .venv has reinstalls
#       torch.
#   TORCH=pypi  plain PyPI, no extra index (for Linux that is the multi-GB CUDA build).
#
# The lock pins the public `torch==2.13.0`, and with PyTorch's index added pip installs
# 2.13.0+cpu (or +cu128): PEP 440 ignores a candidate's local label when the specifier has none,
# so `==2.13.0` matches 2.13.0+cpu, and sorts a local version above the same public one (pip's
# vendored packaging, version._cmpkey: versions without a local segment sort before those with
# one); pip's finder takes the highest matching version (package_finder._sort_key).
PYTHON ?= python3
TORCH ?= auto
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
# The torch build that .venv was installed from: cpu, cu128, ..., or pypi.
TORCH_BUILD := $(VENV)/.torch-build
TORCH_INDEX := https://download.pytorch.org/whl
# The auto probe: a thread bounds the whole request, DNS lookup included, to 5 s.
PROBE := import threading, urllib.request as u; ok = []; t = threading.Thread(target=lambda: ok.append(u.urlopen("$(TORCH_INDEX)/cpu/torch/", timeout=5).status), daemon=True); t.start(); t.join(5); raise SystemExit(ok != [200])

.PHONY: setup demo test test-fast lint format bench lock clean FORCE

ifneq ($(TORCH),auto)
ifneq ($(TORCH),$(shell cat $(TORCH_BUILD) 2>/dev/null))
$(STAMP): FORCE
endif
endif

# requirements.lock's pins (numpy 2.4, scipy 1.17, pandas 3.1, ...) need Python 3.11 or newer.
$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@$(BIN)/python -c 'import sys; sys.exit(sys.version_info < (3, 11))' || { \
	  echo "$(VENV) has $$($(BIN)/python -V 2>&1); requirements.lock needs Python 3.11 or newer:"; \
	  echo "  make clean && make setup PYTHON=python3.12"; exit 1; }
	$(BIN)/python -m pip install --quiet --upgrade pip
	@set -e; torch='$(TORCH)'; extra=; \
	if [ "$$torch" = auto ] && [ -f $(TORCH_BUILD) ]; then \
	  torch=$$(cat $(TORCH_BUILD)); echo "TORCH=auto: $(VENV) keeps its torch build ($$torch)"; \
	elif [ "$$torch" = auto ]; then \
	  if $(BIN)/python -c '$(PROBE)' 2>/dev/null; then torch=cpu; \
	    echo "TORCH=auto: $(TORCH_INDEX)/cpu answered: CPU torch from PyTorch's index"; \
	  else torch=pypi; \
	    echo "TORCH=auto: $(TORCH_INDEX)/cpu not reachable: torch from pip's default index"; \
	  fi; \
	fi; \
	if [ -f $(TORCH_BUILD) ] && [ "$$(cat $(TORCH_BUILD))" != "$$torch" ]; then \
	  echo "$(BIN)/python -m pip uninstall --quiet --yes torch"; \
	  $(BIN)/python -m pip uninstall --quiet --yes torch; \
	fi; \
	[ "$$torch" = pypi ] || extra=" --extra-index-url $(TORCH_INDEX)/$$torch"; \
	echo "$(BIN)/python -m pip install --quiet -c requirements.lock$$extra -e '.[dev,foundation,export]'"; \
	$(BIN)/python -m pip install --quiet -c requirements.lock$$extra -e '.[dev,foundation,export]'; \
	echo "$$torch" > $(TORCH_BUILD)
	touch $(STAMP)

setup: $(STAMP)

FORCE:

demo: setup
	$(BIN)/cops-sweep demo

lint: setup
	$(BIN)/ruff check cops tests benchmarks
	$(BIN)/ruff format --check cops tests benchmarks
	$(BIN)/mypy

format: setup
	$(BIN)/ruff format cops tests benchmarks
	$(BIN)/ruff check --fix cops tests benchmarks

# The suite on 2 test processes (pytest-xdist; a test module stays in one process, so its
# fixtures are built once): most tests wait on real processes (workers, servers, a browser),
# and the other process uses the core meanwhile. PYTEST_WORKERS=0 runs it in one process.
PYTEST_WORKERS ?= 2
PYTEST_PARALLEL = $(if $(filter 0,$(PYTEST_WORKERS)),,-n $(PYTEST_WORKERS) --dist loadscope)

test: lint
	$(BIN)/python -m pytest $(PYTEST_PARALLEL)

# For iterating: no lint, and none of the tests that start servers, clusters, browsers or
# whole sweeps end to end (tests/services, tests/ui, and the end-to-end modules below).
FAST_IGNORE = $(foreach t,$(E2E_TESTS),--ignore=tests/$(t).py)
E2E_TESTS = test_ddp networks/test_overfit sweep/test_demo sweep/test_exactly_once \
  sweep/test_fit_resume sweep/test_gpus sweep/test_models sweep/test_plugins \
  sweep/test_real_data_path sweep/test_recovery sweep/test_table sweep/test_ui_command \
  sweep/test_ui_links sweep/test_user_path

test-fast: setup
	$(BIN)/python -m pytest $(PYTEST_PARALLEL) -m "not slow and not gpu and not services" \
	  --ignore=tests/ui --ignore=tests/services $(FAST_IGNORE)

bench: setup
	$(BIN)/python -m benchmarks

# Rewrites requirements.lock from .venv after a change to pyproject.toml: its header kept, then
# `pip freeze` without the editable cops and with local labels (+cpu, +cu128) stripped.
lock: setup
	{ sed '/^[^#]/,$$d' requirements.lock; \
	  $(BIN)/python -m pip freeze --exclude-editable | grep -v '^#' | sed -E 's/\+[A-Za-z0-9.]+$$//'; \
	} > requirements.lock.new
	mv requirements.lock.new requirements.lock
	touch $(STAMP)

clean:
	rm -rf $(VENV) cops-runs .pytest_cache .mypy_cache .ruff_cache

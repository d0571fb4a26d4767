# Two entry points for a fresh Debian machine (run as root, or with sudo available for apt):
#   make quickstart   set everything up, then run the quickstart slice
#   make test         set everything up, then run the test suite (what CI runs)
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
EXTRAS ?= test
export MUJOCO_GL ?= egl

.PHONY: setup system-deps vulkan test test-portable quickstart clean-venv

# System libraries MuJoCo's EGL rendering and SAPIEN's Vulkan loader need, and the headless browser
# the HTML report test opens the page in; installed only if missing.
SYSTEM_LIBS := libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libvulkan1 chromium
system-deps:
	@missing=""; for p in $(SYSTEM_LIBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system libraries:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $$missing; \
	fi

# The venv is rebuilt only when pyproject.toml (or the example plug-in's) changes. The example policy
# plug-in (docs/plugins.md) is installed too, so the tests run it; --no-deps: it needs nothing mbabench lacks.
$(VENV)/.installed: pyproject.toml examples/mbabench-flow/pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -e ".[$(EXTRAS)]"
	$(PIP) install -q -e examples/mbabench-flow --no-deps
	touch $@

# A newer lavapipe for SAPIEN rendering on CPU, unpacked into ~/.cache (system Mesa untouched).
vulkan:
	bash scripts/install-vulkan.sh

setup: system-deps $(VENV)/.installed vulkan

# One pytest-xdist worker per core, at most 4 (each holds torch and the simulators in memory); the suite's
# processes run one torch thread each, so the workers share the cores instead of fighting over them
# (two workers on two cores: 3.6 min, against 6.4 min in one process, same clone and machine).
test: setup
	source scripts/env.sh && $(PY) -m pytest -q -n logical --maxprocesses 4 tests

# The tests marked `numerics` (closed loops over floating-point results) again under other CPU kernels:
# numpy's BLAS as on a Zen and a Sandy Bridge, torch's kernels at AVX2 and at no SIMD (docs/determinism.md).
# A test that passes only on this machine's kernels fails here.
PORTABLE_KERNELS := "OPENBLAS_CORETYPE=Zen ATEN_CPU_CAPABILITY=avx2" "OPENBLAS_CORETYPE=Sandybridge ATEN_CPU_CAPABILITY=default"
test-portable: setup
	source scripts/env.sh && for kernels in $(PORTABLE_KERNELS); do \
	  echo "test-portable: $$kernels"; env $$kernels $(PY) -m pytest -q -m numerics tests || exit 1; \
	done

quickstart: setup
	source scripts/env.sh && bash scripts/quickstart.sh

clean-venv:
	rm -rf $(VENV)

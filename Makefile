# The two README commands: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEV := $(VENV)/.installed-dev
# pytest-xdist: the tests run in two worker processes, one per core of the machines they are
# timed on (the Ray tests on one of them, `xdist_group("ray")`); WORKERS= runs them in one.
WORKERS ?= -n 2 --dist loadgroup

.PHONY: install demo test check docs bench video openapi lint format

# What worldplan needs to run; the tests, the docs and the benchmarks add the dev extra.
install: $(STAMP)

# uv installs the packages (pip's work, faster); constraints.txt holds every version, so
# that a fresh machine computes the checked-in numbers.
UV := $(BIN)/uv pip install --quiet --python $(BIN)/python -c constraints.txt

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt uv
	$(UV) -e .
	touch $(STAMP)

$(DEV): $(STAMP)
	$(UV) -e '.[dev]'
	touch $(DEV)

# The README's first run: an agent learns dm-control's cartpole balance online through a
# service started on loopback; its last lines are in the README (runs/cartpole-balance/).
demo: $(STAMP)
	$(BIN)/worldplan run cartpole balance --steps 10000 --episodes 10 --seed 0

# Debian's packages the tests use: headless Chromium renders /docs and /redoc offline, and a
# PostgreSQL server (initdb and pg_ctl, started by the tests in a temporary folder on
# loopback) backs the PostgreSQL store's tests. Without root or apt the install is skipped,
# and so are those tests, saying why.
test: $(DEV)
	@missing=""; \
	command -v chromium >/dev/null 2>&1 || missing="$$missing chromium"; \
	command -v initdb >/dev/null 2>&1 || ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 \
		|| missing="$$missing postgresql"; \
	if [ -n "$$missing" ]; then \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
			--no-install-recommends $$missing >/dev/null) \
		|| echo "not installed:$$missing; the tests that need it will be skipped"; \
	fi
	$(BIN)/python -m pytest -q $(WORKERS)

# The fast tier: every test not marked slow (pytest -m slow lists those), no Debian packages.
check: $(DEV)
	$(BIN)/python -m pytest -q $(WORKERS) -m "not slow"

# The documentation site, from docs/ and openapi/openapi.json, into site/ (MkDocs with
# Material; nothing is fetched from the network when the site is read; --strict fails on a
# broken link or anchor).
docs: $(DEV)
	$(BIN)/mkdocs build --strict --quiet

bench: $(DEV)
	$(UV) -e '.[dev,bench]'
	$(BIN)/worldplan bench engine
	$(BIN)/worldplan bench plans
	$(BIN)/worldplan bench step-time
	$(BIN)/worldplan bench service
	$(BIN)/worldplan bench store
	$(BIN)/worldplan bench load --ray

# The arm-ball episodes rendered headless by MuJoCo through EGL (Mesa's software renderer).
EGL_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0
video: $(STAMP)
	dpkg -s $(EGL_PACKAGES) >/dev/null 2>&1 || \
		(apt-get update && apt-get install -y --no-install-recommends $(EGL_PACKAGES))
	$(BIN)/worldplan experiment arm-ball --video

openapi: $(STAMP)
	$(BIN)/worldplan openapi --output openapi/openapi.json

lint: $(DEV)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(DEV)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

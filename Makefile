# R2R Supervisor — the two commands of the Quick start, and their helpers.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
R2R_PORT ?= 8000
STAMP   = $(VENV)/.installed

.PHONY: run test test-sqlite test-slow test-e2e test-postgres compose-check lint typecheck install clean bench models chromium audit \
	lock release-check nginx mosquitto

# The installed modules' bytecode is compiled here, not left to their first import: where the environment sets
# PYTHONDONTWRITEBYTECODE=1 (this machine does) Python never writes it, and every process would compile
# every module it imports from source (docs/BENCHMARKS.md, ci28).
$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet --no-compile --require-hashes --no-deps -r requirements.lock  # what the image runs, hash-pinned
	$(BIN)/pip install --quiet --no-compile -e '.[test,plot,postgres]'
	$(BIN)/python -m compileall -q -j 0 $(VENV)/lib  # their bytecode on every core (pip compiles one file at a time)
	$(BIN)/python -m control_core.runtime.compile  # compile the numba kernels into their on-disk cache (once)
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	R2R_PORT=$(R2R_PORT) $(BIN)/r2r serve --port $(R2R_PORT)

lint: $(STAMP)
	$(BIN)/ruff check control_core backend tests benchmarks
	$(BIN)/lint-imports --no-cache --no-logo  # control_core's and backend's layers and cycles: pyproject.toml [tool.importlinter]

typecheck: $(STAMP)
	$(BIN)/mypy

# Dependency audit (pip-audit, PyPI's advisory data) of the image's requirements.lock and of .venv, with the
# exception list .ci/audit-exceptions.txt (docs/SECURITY.md); says NOT AUDITED, without failing, where the
# advisory data is unreachable — except in a release build (release-check), where that fails, and so does a
# base image not pinned by digest.
audit: $(STAMP)
	$(BIN)/python .ci/audit.py

release-check: $(STAMP)
	R2R_RELEASE=1 $(BIN)/python .ci/audit.py

# requirements.lock: the image's packages, hash-pinned, resolved from pyproject.toml (pip lock).
lock: $(STAMP)
	$(BIN)/python .ci/lock.py

# The HMI's browser tests drive Debian's Chromium (`playwright install` cannot download browsers here).
CHROMIUM = /usr/bin/chromium
chromium:
	test -x $(CHROMIUM) || (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium)

# The notification tests publish to a real MQTT broker: Debian's mosquitto (started by the test on a free port).
mosquitto:
	test -x /usr/sbin/mosquitto || (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends mosquitto)

# The suite runs on TEST_WORKERS pytest-xdist processes, a test module per process at a time (--dist loadfile: a
# module's services and fixtures are set up once), the longest modules handed out first (tests/conftest.py FIRST;
# xdist's own order, the modules with the most tests first, left the longest to the end: docs/BENCHMARKS.md).
# The PostgreSQL pass follows the SQLite pass.
TEST_WORKERS ?= 2
XDIST = -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder
PG_INSTALLED = $(shell ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || command -v pg_ctl >/dev/null && echo yes)

# `make test` also runs the database tests on a real PostgreSQL when its server binaries are installed
# (Debian's postgresql package; tests/helpers/pg_server.py starts a throw-away cluster), else says it skipped them.
# The static checks run side by side with the SQLite pass (each one's output printed whole when it ends: the
# SQLite pass's last).
test: $(STAMP) chromium mosquitto nginx
ifeq ($(PG_INSTALLED),yes)
	@$(MAKE) --no-print-directory -j5 --output-sync=target lint typecheck audit compose-check test-sqlite \
		R2R_TEST_PG_PASS_FOLLOWS=1
	@$(MAKE) --no-print-directory test-postgres
else
	@$(MAKE) --no-print-directory -j5 --output-sync=target lint typecheck audit compose-check test-sqlite
	@echo "make test: PostgreSQL is not installed: skipped test-postgres (apt-get install postgresql)"
endif

# Every test but the slow ones, each database a SQLite file (the tests of what only PostgreSQL does are left to
# test-postgres when R2R_TEST_PG_PASS_FOLLOWS=1).
test-sqlite: $(STAMP)
	R2R_TEST_PG_PASS_FOLLOWS=$(R2R_TEST_PG_PASS_FOLLOWS) $(BIN)/pytest -m "not slow" $(XDIST)

# The database tests again, against a real PostgreSQL server (R2R_TEST_DB=postgres): the modules whose subject is
# what the database stores and answers (tests/backend/conftest.py POSTGRES_PASS); the rest runs on SQLite only.
test-postgres: $(STAMP)
	R2R_TEST_DB=postgres $(BIN)/pytest -m "not slow" $(XDIST) tests/backend

# The TLS proxy's config is checked by a real `nginx -t` (tests/deploy/test_deployment.py): Debian's nginx, installed
# here if missing (not started).
nginx:
	@command -v nginx >/dev/null || test -x /usr/sbin/nginx || { DEBIAN_FRONTEND=noninteractive apt-get install -y \
		--no-install-recommends nginx-light >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
		apt-get install -y --no-install-recommends nginx-light >/dev/null; }; }

# docker-compose.yml must be valid for Debian's docker-compose (installed here if missing, no engine needed).
COMPOSE_ENV = R2R_SECRET_KEY=compose-config-check POSTGRES_PASSWORD=compose-config-check
compose-check:
	@command -v docker-compose >/dev/null || { apt-get install -y --no-install-recommends docker-compose >/dev/null \
		|| { apt-get update -qq && apt-get install -y --no-install-recommends docker-compose >/dev/null; }; }
	$(COMPOSE_ENV) docker-compose -f docker-compose.yml config -q
	$(COMPOSE_ENV) docker-compose -f docker-compose.yml --profile postgres config -q
	$(COMPOSE_ENV) docker-compose -f docker-compose.yml --profile postgres --profile mqtt config -q

test-e2e: $(STAMP) chromium
	$(BIN)/pytest tests/e2e

test-slow: $(STAMP)
	$(BIN)/pytest -m slow

bench: $(STAMP)
	$(BIN)/r2r bench

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

# Regenerate the monitor models shipped in control_core/models (the 900k-sample healthy dataset, ~1.5 min each).
models: $(STAMP)
	$(BIN)/r2r train --preset rich --out control_core/models/monitor-rich.npz
	$(BIN)/r2r train --preset paper --out control_core/models/monitor-paper.npz

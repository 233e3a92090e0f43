"""The whole suite: the shared helpers (``tests/helpers``: serving ``r2r``, PostgreSQL, recipes) importable
from every folder, and the secrets canary watching every test."""

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "helpers"))

import canary

FIRST: tuple[str, ...] = (
    "test_api_fuzz.py", "test_kill_cycles.py", "test_backup_restore.py", "test_jobs_serve.py",
    "test_two_lines_postgres.py", "test_commissioning_serve.py", "test_hostile_input.py", "test_pipeline_serve.py",
)
"""The modules that take longest (``--durations``: a minute or more on two loaded cores), handed out first: under
pytest-xdist's ``--dist loadfile`` (``make test``) a long module handed out last keeps one worker busy while the
other has nothing left. The HMI's browser tests (tests/e2e) come next, together: their browser and service
are set up once per worker that runs them (tests/e2e/conftest.py)."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    missing = set(FIRST) - {p.name for p in Path(__file__).parent.rglob("test_*.py")}
    if missing:  # a renamed module would silently lose its place
        raise pytest.UsageError(f"FIRST names modules that do not exist: {sorted(missing)}")
    rank = {name: i for i, name in enumerate(FIRST)}
    items.sort(key=lambda item: (rank.get(item.path.name, len(FIRST)), "tests/e2e/" not in item.path.as_posix()))


@pytest.fixture(scope="session", autouse=True)
def _canary_watching() -> Iterator[None]:
    """The secrets canary (tests/helpers/canary.py) watches every response, WebSocket message and log record."""
    with pytest.MonkeyPatch.context() as mp:
        canary.install(mp)
        yield


@pytest.fixture(autouse=True)
def _no_secret_leaked(request: pytest.FixtureRequest) -> Iterator[None]:
    canary.assert_clean(f"before {request.node.nodeid}, by an earlier fixture's teardown")
    yield
    canary.assert_clean(request.node.nodeid)

"""The whole suite: the shared helpers (``tests/helpers``: serving ``r2r``, PostgreSQL, recipes) importable
from every folder, and the secrets canary watching every test."""

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "helpers"))

import canary

FIRST: tuple[str, ...] = (
    "test_api_fuzz.py", "test_kill_cycles.py", "test_jobs_serve.py", "test_commissioning_serve.py",
    "test_backup_restore.py", "test_two_lines_postgres.py", "test_stream.py", "test_pipeline_serve.py",
    "test_hostile_input.py", "test_one_host.py", "test_api_contract.py", "test_disk_faults.py", "test_simulate.py",
    # the HMI's browser tests, together (their Chromium and service are set up once by each worker that runs them,
    # tests/e2e/conftest.py), the longest first
    "test_hmi_screens.py", "test_hmi_operator.py", "test_hmi_commissioning.py", "test_hmi_site.py",
    "test_hmi_winder.py", "test_hmi_comm_alarms.py", "test_hmi_shift.py",
)
"""The modules that take longest (``--durations`` of a fresh clone's ``make test``: half a minute or more on two
loaded cores), handed out first in this order, the browser tests after the others; then every other browser test,
then the rest in the order they are collected. Under pytest-xdist's ``--dist loadfile`` (``make test``) a long
module handed out last keeps one worker busy while the other has nothing left to do: xdist's own order (the
modules with the most tests first) left the single-test fuzzer and kill-cycle modules to the end
(docs/BENCHMARKS.md)."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    missing = set(FIRST) - {p.name for p in Path(__file__).parent.rglob("test_*.py")}
    if missing:  # a renamed module would silently lose its place
        raise pytest.UsageError(f"FIRST names modules that do not exist: {sorted(missing)}")
    rank = {name: i for i, name in enumerate(FIRST)}

    def key(item: pytest.Item) -> tuple[int, int]:
        """The long modules, then every browser test (the long ones first), then the rest as collected."""
        place = rank.get(item.path.name)
        group = 1 if "tests/e2e/" in item.path.as_posix() else 0 if place is not None else 2
        return group, len(FIRST) if place is None else place

    items.sort(key=key)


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

"""The whole suite: the shared helpers (``tests/helpers``: serving ``r2r``, PostgreSQL, recipes) importable
from every folder, and the secrets canary watching every test."""

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "helpers"))

import canary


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

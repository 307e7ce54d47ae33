"""Shared fixtures. Tests mirror the source tree: protocol/, graphs/, services/, deploy/."""

from __future__ import annotations

import os
import random
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support import RouterProcess, start_router

REPO = Path(__file__).resolve().parent.parent
GRAPHS = REPO / "graphs"


@pytest.fixture
def rng(request: pytest.FixtureRequest) -> random.Random:
    """A seeded generator; the seed is printed so a failure can be replayed with
    EAOG_TEST_SEED=<seed>."""
    seed = int(os.environ.get("EAOG_TEST_SEED", random.randrange(2**32)))
    print(f"{request.node.nodeid}: seed {seed}")
    return random.Random(seed)


@pytest.fixture(autouse=True, scope="session")
def private_state(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Stacks keep their access folders under $XDG_STATE_HOME: a temporary one, never the
    home of whoever runs the tests."""
    before = os.environ.get("XDG_STATE_HOME")
    os.environ["XDG_STATE_HOME"] = str(tmp_path_factory.mktemp("state"))
    os.environ.pop("EAOG_CREDENTIALS", None)
    yield
    if before is None:
        os.environ.pop("XDG_STATE_HOME", None)
    else:
        os.environ["XDG_STATE_HOME"] = before


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Slow tests get twice the timeout of the others (pyproject.toml's ``timeout``: a hung
    test fails with every thread's stack, and the run goes on)."""
    for item in items:
        if item.get_closest_marker("slow") is not None and \
                item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(600))


@pytest.fixture
def router() -> Iterator[RouterProcess]:
    """A real zenoh router process on a free loopback port, stopped after the test."""
    router = start_router()
    try:
        yield router
    finally:
        router.stop()

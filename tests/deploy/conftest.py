"""Fixtures of the deploy tests that start supervisors."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from eaog.deploy.supervisor import Supervisor
from tests.support import free_port


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def supervisors() -> Iterator[list[Supervisor]]:
    """Supervisors made by a test, always stopped (which reaps every child)."""
    made: list[Supervisor] = []
    yield made
    for supervisor in made:
        supervisor.stop()

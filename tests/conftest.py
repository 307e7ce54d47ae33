"""Shared fixtures. Tests mirror the source tree: protocol/, graphs/, services/, deploy/."""

from __future__ import annotations

import os
import random
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
GRAPHS = REPO / "graphs"


@pytest.fixture
def rng(request: pytest.FixtureRequest) -> random.Random:
    """A seeded generator; the seed is printed so a failure can be replayed with
    EAOG_TEST_SEED=<seed>."""
    seed = int(os.environ.get("EAOG_TEST_SEED", random.randrange(2**32)))
    print(f"{request.node.nodeid}: seed {seed}")
    return random.Random(seed)

"""The benchmark peer really solves Hanoi optimally (CI installs it: setup.sh --bench)."""

from __future__ import annotations

import pytest

from eaog.deploy import peer_fd as fd
from tests.services.test_task_planner import assert_legal_hanoi

pytestmark = pytest.mark.skipif(not fd.is_available(),
                                reason="Fast Downward not installed (setup.sh --bench)")


@pytest.mark.parametrize("disks", [1, 3])
def test_fast_downward_plan_is_optimal_and_legal(disks: int) -> None:
    result = fd.solve_hanoi(disks, timeout_s=120)
    assert result.plan_length == len(result.moves) == 2**disks - 1
    assert "SOLVED_OPTIMALLY" in result.engine
    assert_legal_hanoi(disks, result.moves)
    assert 0 < result.solve_s <= result.total_s

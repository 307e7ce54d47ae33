"""The service programs are found, not listed: each package that runs as a program is one,
and each of them has the one skeleton (``node.PROGRAM``) the stack and ``--in-process`` run."""

from __future__ import annotations

from eaog.services.program import SERVICE_PROGRAMS, Program, program


def test_every_service_package_that_runs_is_a_program_and_only_those() -> None:
    assert {"knowledge_base", "world", "robot", "motion_planner", "perception", "tmp_interface",
            "task_planner", "recorder", "device", "viewer", "console"} == set(SERVICE_PROGRAMS)
    for name in SERVICE_PROGRAMS:
        found = program(name)
        assert isinstance(found, Program) and found.name == name, name

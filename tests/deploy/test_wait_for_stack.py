"""`eaog run` on a stack that lacks a service (a robot's driver that is not running): it
says early which ones it waits for, and names them when it gives up, before any mission."""

from __future__ import annotations

import io
import threading
import time

import pytest

from eaog.deploy.mission import wait_for_stack
from eaog.deploy.mission_stack import StackError
from eaog.services.transport import Node
from tests.services.transport.conftest import inproc_endpoint
from tests.support import client_config


def test_a_missing_driver_is_named_early_and_when_the_run_gives_up() -> None:
    endpoint = inproc_endpoint()
    with Node(client_config(endpoint), name="kb") as kb, \
            Node(client_config(endpoint), name="eaog-run") as run:
        kb.declare_alive("knowledge_base")
        said = io.StringIO()
        with pytest.raises(StackError, match=r"services not alive after 0\.4 s: robot_pr2-b$"):
            wait_for_stack(run, ["knowledge_base", "robot_pr2-b"], said, notice_s=0.2,
                           timeout_s=0.4)
        assert said.getvalue() == "eaog run: waiting for robot_pr2-b (up to 0.4 s in all)\n"


def test_a_service_that_comes_late_is_waited_for() -> None:
    endpoint = inproc_endpoint()
    with Node(client_config(endpoint), name="driver") as driver, \
            Node(client_config(endpoint), name="eaog-run") as run:
        threading.Timer(0.3, lambda: driver.declare_alive("robot_pr2-b")).start()
        said = io.StringIO()
        start = time.monotonic()
        wait_for_stack(run, ["robot_pr2-b"], said, notice_s=0.1, timeout_s=10.0)
        assert time.monotonic() - start < 10.0
        assert "waiting for robot_pr2-b" in said.getvalue()

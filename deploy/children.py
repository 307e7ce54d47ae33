"""Child processes of the benches and the two-host runner, read line by line."""

from __future__ import annotations

import contextlib
import os
import queue
import re
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from typing import IO, Final

#: How long a child has to end after SIGINT, and its output to drain.
_STOP_S: Final = 60.0


class Child:
    """A child process whose output (stdout and stderr, merged) is read line by line on a
    thread, so it never blocks on a full pipe; in a session of its own, so that stopping it
    reaches what it started."""

    def __init__(self, name: str, argv: list[str], log: IO[str] | None) -> None:
        self.name = name
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        self.process = subprocess.Popen(argv, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, text=True,
                                        env={**os.environ, "PYTHONUNBUFFERED": "1"},
                                        start_new_session=True)
        self._reader = threading.Thread(target=self._pump, args=(log,), daemon=True)
        self._reader.start()

    def _pump(self, log: IO[str] | None) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            if log is not None:
                log.write(f"[{self.name}] {line}")
                log.flush()
            self.lines.put(line)
        self.lines.put(None)

    def until(self, pattern: str | None, timeout_s: float) -> Iterator[str]:
        """Lines until one matches ``pattern`` (None: until the output ends); RuntimeError
        when it ends first or ``timeout_s`` passes."""
        regex = None if pattern is None else re.compile(pattern)
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                if regex is None:
                    return
                raise RuntimeError(f"{self.name} ended before {pattern!r}:\n"
                                   + "".join(self.seen[-15:]))
            self.seen.append(line)
            yield line
            if regex is not None and regex.search(line):
                return
        raise RuntimeError(f"{self.name}: no {pattern!r} within {timeout_s:g} s:\n"
                           + "".join(self.seen[-15:]))

    def wait_for(self, pattern: str, timeout_s: float) -> None:
        for _ in self.until(pattern, timeout_s):
            pass

    def stop(self) -> int | None:
        """SIGINT, then SIGKILL to its whole session after ``_STOP_S``; its exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(_STOP_S)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(_STOP_S)
        self._reader.join(_STOP_S)  # its output drained to the end
        if self.process.stdout is not None:
            self.process.stdout.close()
        return self.process.returncode

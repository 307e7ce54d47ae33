"""Whether this interpreter's environment holds exactly a lock's packages.

``python deploy/lock_check.py deploy/requirements.lock`` exits 1 and names every package that
is missing, at another version, or not in the lock. deploy/setup.sh runs it after every
install, so a .venv that drifted from the lock (a package added by hand, a stale one left
behind) is said at once rather than found by a failing test. Standard library only: it
runs before anything else is trusted.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

# Installers and the project itself are not pinned by the lock.
UNLOCKED = frozenset({"pip", "eaog"})


def canonical(name: str) -> str:
    """A distribution name as indexes compare them (PEP 503)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(lock: Path) -> dict[str, str]:
    """The ``name==version`` lines of a pip-compile lock, by canonical name."""
    found: dict[str, str] = {}
    for line in lock.read_text().splitlines():
        match = re.match(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)", line)
        if match:
            found[canonical(match.group(1))] = match.group(2)
    return found


def installed() -> dict[str, str]:
    """Every distribution this interpreter sees, by canonical name."""
    return {canonical(d.metadata["Name"]): d.version for d in metadata.distributions()}


def differences(lock: Path) -> list[str]:
    """What keeps this environment from being the lock, one line per package; empty if equal."""
    want = pins(lock)
    have = {name: v for name, v in installed().items() if name not in UNLOCKED}
    lines = [f"{name}: locked {v}, not installed" for name, v in want.items() if name not in have]
    lines += [f"{name}: locked {want[name]}, installed {v}" for name, v in have.items()
              if name in want and want[name] != v]
    lines += [f"{name}: installed {v}, not in the lock" for name, v in have.items()
              if name not in want]
    return sorted(lines)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python deploy/lock_check.py LOCKFILE", file=sys.stderr)
        return 2
    lock = Path(argv[0])
    wrong = differences(lock)
    for line in wrong:
        print(f"lock_check: {line}", file=sys.stderr)
    if wrong:
        print(f"lock_check: this environment is not {lock} ({len(wrong)} differences)",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

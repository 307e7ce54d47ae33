"""The pictures ``eaog bench`` writes beside its ``.md`` files, and the machine they name.

matplotlib is in the ``dev`` extra (``deploy/setup.sh`` installs it); without it a bench
still writes its tables and says that it drew no picture.
"""

from __future__ import annotations

import contextlib
import os
import platform
import sys
from pathlib import Path
from typing import Any


def cpu_count() -> int:
    """The CPUs this process may run on (what a 2-core CI machine or a taskset allows)."""
    return len(os.sched_getaffinity(0))


def machine() -> str:
    """The machine, as a results file names it: CPUs, their model, Python."""
    model = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = f" ({line.split(':', 1)[1].strip()})"
                break
    return (f"{cpu_count()} CPUs{model}, {platform.python_implementation()} "
            f"{platform.python_version()}")


def pyplot() -> Any:
    """matplotlib's pyplot without a display, or None (then a bench writes no picture)."""
    try:
        import matplotlib
    except ImportError:
        print("no picture: matplotlib is not installed (bash deploy/setup.sh installs it)",
              file=sys.stderr)
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(plt: Any, figure: Any, path: Path) -> None:
    """Write a bench's picture, the machine named at its foot."""
    figure.text(0.01, 0.01, machine(), fontsize="x-small", color="grey")
    figure.tight_layout(rect=(0, 0.03, 1, 1))
    figure.savefig(path, dpi=110)
    plt.close(figure)

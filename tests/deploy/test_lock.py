"""The locks pin what pyproject.toml asks for, and the suite runs in the environment they name."""

from __future__ import annotations

import os
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from eaog.deploy import lock_check

ROOT = Path(__file__).resolve().parents[2]
DEV_LOCK = ROOT / "deploy" / "requirements.lock"
BENCH_LOCK = ROOT / "deploy" / "requirements-bench.lock"


def _requirements(*extras: str) -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = [Requirement(r) for r in project["dependencies"]]
    for extra in extras:
        wanted += [Requirement(r) for r in project["optional-dependencies"][extra]]
    build = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    return wanted + [Requirement(r) for r in build]


@pytest.mark.parametrize(("lock", "extras"), [(DEV_LOCK, ("dev",)),
                                               (BENCH_LOCK, ("dev", "bench"))])
def test_each_lock_pins_every_requirement_within_its_range(
        lock: Path, extras: tuple[str, ...]) -> None:
    pins = lock_check.pins(lock)
    for requirement in _requirements(*extras):
        name = lock_check.canonical(requirement.name)
        assert name in pins, f"{name} is asked for by pyproject.toml but not in {lock.name}: " \
                             "run bash deploy/lock.sh"
        assert requirement.specifier.contains(pins[name], prereleases=True), \
            f"{lock.name} pins {name}=={pins[name]}, outside pyproject.toml's {requirement}"


def test_every_line_of_the_locks_carries_hashes() -> None:
    for lock in (DEV_LOCK, BENCH_LOCK):
        text = lock.read_text()
        assert text.count("--hash=sha256:") >= len(lock_check.pins(lock))
        assert "://" not in text, f"{lock.name} names an index address"


def test_the_dev_lock_is_the_bench_lock_without_the_bench_packages() -> None:
    dev, bench = lock_check.pins(DEV_LOCK), lock_check.pins(BENCH_LOCK)
    assert {name: bench.get(name) for name in dev} == dev
    assert {"unified-planning", "up-fast-downward"} <= bench.keys() - dev.keys()


@pytest.mark.skipif(os.environ.get("EAOG_UNLOCKED") == "1",
                    reason="deploy/test.sh --latest: the newest releases, not the lock")
def test_the_suite_runs_in_exactly_the_locked_environment() -> None:
    stamp = Path(sys.prefix) / ".eaog-installed"
    if not stamp.exists():
        pytest.skip(f"{sys.prefix} was not made by deploy/setup.sh")
    lock = ROOT / stamp.read_text().split()[1]
    assert lock_check.differences(lock) == []


def test_lock_check_names_a_package_at_another_version(tmp_path: Path) -> None:
    lock = tmp_path / "requirements.lock"
    here = lock_check.installed()
    pinned = {name: version for name, version in here.items()
              if name not in lock_check.UNLOCKED}
    name = next(iter(sorted(pinned)))
    pinned[name] = "0.0.0.dev0"
    pinned["not-a-package-anywhere"] = "1.0"
    lock.write_text("".join(f"{n}=={v} \\\n    --hash=sha256:00\n" for n, v in pinned.items()))
    assert lock_check.differences(lock) == sorted([
        f"{name}: locked 0.0.0.dev0, installed {here[name]}",
        "not-a-package-anywhere: locked 1.0, not installed"])
    assert lock_check.main([str(lock)]) == 1

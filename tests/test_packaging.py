"""The installed packages are the repository's: every folder with an ``__init__.py`` under a
root of pyproject.toml's ``package-dir`` is listed in its ``packages``, and nothing else. The
list stays in pyproject.toml because the top level of the repository holds no setup.py; this
test is what makes a new package impossible to forget (it would be missing from a wheel)."""

from __future__ import annotations

import tomllib

from tests.conftest import REPO


def test_every_package_of_the_tree_is_installed_and_only_those() -> None:
    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = set()
    for name, folder in setuptools["package-dir"].items():
        root = REPO / folder
        for init in root.rglob("__init__.py"):
            found.add(".".join([name, *init.parent.relative_to(root).parts]))
    listed = set(setuptools["packages"])
    assert not found - listed, f"add to pyproject.toml's packages: {sorted(found - listed)}"
    assert not listed - found, f"no such package any more: {sorted(listed - found)}"

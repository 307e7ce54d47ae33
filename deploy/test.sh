#!/usr/bin/env bash
# Sets up (deploy/setup.sh), then runs the project's checks: ruff, mypy, and the tests.
# Extra arguments go to pytest, e.g. bash deploy/test.sh -m "not slow" -x
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/setup.sh --bench

echo "== ruff"
.venv/bin/ruff check protocol graphs services deploy tests

echo "== mypy"
# The installed package `eaog` maps onto the top-level folders; mypy needs the folders
# under that name, so it checks a tree of links laid out like the installed package.
tree="$(mktemp -d)"
trap 'rm -rf "$tree"' EXIT
mkdir "$tree/eaog"
for pair in protocol:protocol graphs:graphs/engine services:services deploy:deploy; do
  ln -s "$PWD/${pair#*:}" "$tree/eaog/${pair%%:*}"
done
(cd "$tree" && MYPYPATH="$tree" "$OLDPWD/.venv/bin/mypy" --config-file "$OLDPWD/pyproject.toml" -p eaog)

echo "== pytest"
.venv/bin/python -m pytest "$@"

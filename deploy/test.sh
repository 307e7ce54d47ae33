#!/usr/bin/env bash
# Sets up (deploy/setup.sh --bench: the locked packages), then runs the project's checks:
# ruff, mypy, and the tests, printing the 25 slowest.
# Usage: bash deploy/test.sh [--latest] [PYTEST ARGS...]
#   --latest  the same checks in a throwaway environment holding the newest releases that
#             pyproject.toml allows, .venv untouched: run it before refreshing the locks
#             (deploy/lock.sh) and now and then, so a new release that breaks eaog is seen
#             before it reaches a lock.
#   -m slow   the long end-to-end runs left out of the default suite (see pyproject.toml)
# Extra arguments go to pytest, e.g. bash deploy/test.sh -x -k stack
set -euo pipefail
cd "$(dirname "$0")/.."

venv="$PWD/.venv"
if [ "${1:-}" = "--latest" ]; then
  shift
  scratch="$(mktemp -d)"
  trap 'rm -rf "$scratch"' EXIT
  venv="$scratch/venv"
  bash deploy/setup.sh --system-only
  echo "== installing the newest eaog[dev,bench] into a throwaway environment"
  "${PYTHON:-python3}" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --upgrade pip
  "$venv/bin/python" -m pip install -q -e ".[dev,bench]"
  "$venv/bin/python" -m pip freeze --exclude-editable | sed 's/^/   /'
  # Tells the lock's own test that this environment is not the lock on purpose.
  export EAOG_UNLOCKED=1
else
  bash deploy/setup.sh --bench
fi

echo "== ruff"
"$venv/bin/ruff" check protocol graphs services deploy tests

echo "== mypy"
# The installed package `eaog` maps onto the top-level folders; mypy needs the folders
# under that name, so it checks a tree of links laid out like the installed package.
tree="$(mktemp -d)"
trap 'rm -rf "$tree" ${scratch:+"$scratch"}' EXIT
mkdir "$tree/eaog"
for pair in protocol:protocol graphs:graphs/engine services:services deploy:deploy; do
  ln -s "$PWD/${pair#*:}" "$tree/eaog/${pair%%:*}"
done
(cd "$tree" && MYPYPATH="$tree" "$venv/bin/mypy" --config-file "$OLDPWD/pyproject.toml" -p eaog)

echo "== pytest"
"$venv/bin/python" -m pytest --durations=25 "$@"

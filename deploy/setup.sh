#!/usr/bin/env bash
# Sets up eaog on a fresh Debian machine: system packages (Graphviz, for `eaog graph render`),
# a virtual environment in .venv, and the project in it (editable, with the dev tools).
# Idempotent and quick when nothing changed. Usage: bash deploy/setup.sh [--bench]
#   --bench  also install the peer planner (Fast Downward) for `eaog bench task-planning`
set -euo pipefail
cd "$(dirname "$0")/.."

extras="dev"
for arg in "$@"; do
  case "$arg" in
    --bench) extras="dev,bench" ;;
    *) echo "setup.sh: unknown option $arg (known: --bench)" >&2; exit 2 ;;
  esac
done

if ! command -v dot >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    echo "== installing Graphviz (apt-get)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq graphviz >/dev/null
  elif command -v sudo >/dev/null 2>&1; then
    sudo apt-get update -qq
    sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq graphviz >/dev/null
  else
    echo "setup.sh: Graphviz is missing and cannot be installed without root;" \
         "graph rendering to SVG/PNG will not work (Mermaid and DOT output still do)" >&2
  fi
fi

python="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "== creating .venv with $($python --version)"
  "$python" -m venv .venv
fi

stamp=".venv/.eaog-installed"
want="$(cat pyproject.toml | sha256sum | cut -c1-16) $extras"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "== installing eaog[$extras] into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".[$extras]"
  echo "$want" > "$stamp"
fi

#!/usr/bin/env bash
# Sets up eaog on a fresh Debian machine: system packages (Graphviz, for `eaog graph render`;
# OpenSSL's command, which makes a multi-host stack's TLS certificates; iproute2; Chromium, the
# headless browser of the operator console's tests), a virtual environment in .venv, and the project in it (editable, with the dev tools).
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

missing=()
command -v dot >/dev/null 2>&1 || missing+=(graphviz)
command -v openssl >/dev/null 2>&1 || missing+=(openssl)
command -v ip >/dev/null 2>&1 || missing+=(iproute2)
# The operator console's tests drive the page in a real headless browser.
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
if [ "${#missing[@]}" -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "== installing ${missing[*]} (apt-get)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  elif command -v sudo >/dev/null 2>&1; then
    sudo apt-get update -qq
    sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "setup.sh: ${missing[*]} missing and cannot be installed without root;" \
         "graph rendering to SVG/PNG (graphviz), TLS stacks (openssl), eaog twohost (iproute2) and the console's browser tests (chromium) will not work" >&2
  fi
fi

python="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "== creating .venv with $($python --version)"
  "$python" -m venv .venv
fi

stamp=".venv/.eaog-installed"
hash="$(sha256sum < pyproject.toml | cut -c1-16)"
have="$(cat "$stamp" 2>/dev/null || true)"
# Up to date when pyproject.toml is unchanged and what is installed covers what is asked.
if [ "$have" = "$hash $extras" ] || [ "$have" = "$hash dev,bench" ]; then
  exit 0
fi
echo "== installing eaog[$extras] into .venv"
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[$extras]"
echo "$hash $extras" > "$stamp"

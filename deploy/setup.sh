#!/usr/bin/env bash
# Sets up eaog on a fresh Debian machine: system packages (Graphviz, for `eaog graph render`;
# OpenSSL's command, which makes a multi-host stack's TLS certificates; iproute2; Chromium, the
# headless browser of the operator console's tests), a virtual environment in .venv holding
# exactly the locked Python packages (deploy/requirements.lock: every version and hash), and
# the project in it, editable. Idempotent and quick when nothing changed.
# Usage: bash deploy/setup.sh [--bench | --system-only]
#   --bench        the bench lock instead: also the peer planner (Fast Downward) for
#                  `eaog bench task-planning`, as CI has it
#   --system-only  the system packages alone (deploy/test.sh --latest makes its own venv)
# The locks are refreshed by deploy/lock.sh; `bash deploy/test.sh --latest` tries the newest
# releases that pyproject.toml allows without touching .venv.
set -euo pipefail
cd "$(dirname "$0")/.."

lock="deploy/requirements.lock"
system_only=0
for arg in "$@"; do
  case "$arg" in
    --bench) lock="deploy/requirements-bench.lock" ;;
    --system-only) system_only=1 ;;
    *) echo "setup.sh: unknown option $arg (known: --bench, --system-only)" >&2; exit 2 ;;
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

[ "$system_only" = 1 ] && exit 0

# .venv's stamp names the packages it holds (a lock's pins and hashes, its comments left out)
# and the pyproject.toml its project was installed from (the entry points live in the
# editable install's metadata).
stamp=".venv/.eaog-installed"
pins() { grep -v '^ *#' "$1" | sha256sum | cut -c1-16; }
want="$(pins "$lock") $lock"
bench="$(pins deploy/requirements-bench.lock) deploy/requirements-bench.lock"
dev="$(pins deploy/requirements.lock) deploy/requirements.lock"
project="$(sha256sum < pyproject.toml | cut -c1-16)"
[ -f "$stamp" ] && read -r have_pins have_lock have_project < "$stamp" || true
have="${have_pins:-} ${have_lock:-}"
# The bench lock holds the dev lock's versions and more, so it covers both.
if [ "$have" = "$want" ] || [ "$have" = "$bench" ]; then
  packages="$have"
else
  packages="$want"
  python="${PYTHON:-python3}"
  # Adding the bench lock to the dev lock only adds packages; any other change starts from
  # an empty environment, so nothing outside the lock stays behind.
  if [ ! -x .venv/bin/python ] || ! { [ "$have" = "$dev" ] && [ "$want" = "$bench" ]; }; then
    [ -d .venv ] && echo "== .venv holds another set than $lock: making it anew"
    rm -rf .venv
    echo "== creating .venv with $($python --version)"
    "$python" -m venv .venv
  fi
  echo "== installing $lock into .venv"
  .venv/bin/python -m pip install -q --require-hashes -r "$lock"
  have_project=""
fi
if [ "${have_project:-}" != "$project" ]; then
  .venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
  .venv/bin/python deploy/lock_check.py "${packages#* }"
fi
echo "$packages $project" > "$stamp"

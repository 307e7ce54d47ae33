#!/usr/bin/env bash
# Writes the locks that deploy/setup.sh installs: every Python package of eaog, its dev
# tools and its build backend, each pinned with the hashes of its files (pip-tools).
# Usage: bash deploy/lock.sh [--upgrade]
#   (none)     after pyproject.toml's dependencies changed: adds and drops what changed and
#              keeps every other pin
#   --upgrade  every package to the newest release pyproject.toml allows; run
#              `bash deploy/test.sh --latest` first (it tries those releases), then commit
#              the two files this writes
#   deploy/requirements.lock        runtime + dev   (bash deploy/setup.sh)
#   deploy/requirements-bench.lock  + bench         (bash deploy/setup.sh --bench; CI)
# Why pip-tools and not uv.lock: the files name packages, versions and hashes only (no index
# addresses), and pip installs them through the machine's own pip configuration.
set -euo pipefail
cd "$(dirname "$0")/.."

upgrade=()
for arg in "$@"; do
  case "$arg" in
    --upgrade) upgrade=(--upgrade) ;;
    *) echo "lock.sh: unknown option $arg (known: --upgrade)" >&2; exit 2 ;;
  esac
done

python="${PYTHON:-python3}"
tools="$(mktemp -d)"
trap 'rm -rf "$tools"' EXIT
"$python" -m venv "$tools"
"$tools/bin/python" -m pip install -q "pip-tools==7.7.0"

compile() {  # compile OUTPUT EXTRA... : one lock of pyproject.toml with these extras
  local output="$1"; shift
  local extras=()
  for extra in "$@"; do extras+=(--extra "$extra"); done
  "$tools/bin/pip-compile" --quiet --generate-hashes --allow-unsafe --strip-extras \
    --no-emit-index-url --no-emit-find-links --no-emit-trusted-host --annotation-style line \
    --all-build-deps "${upgrade[@]}" "${extras[@]}" --output-file "$output" pyproject.toml
}

# The bench lock is the whole set; the dev lock starts from it (pip-compile keeps the pins of
# the file it overwrites), so every package the two share has one version.
compile deploy/requirements-bench.lock dev bench
cp deploy/requirements-bench.lock deploy/requirements.lock
upgrade=()
compile deploy/requirements.lock dev
# pip-compile writes the command line with the temporary paths; keep the one to run.
sed -i "s|^#    pip-compile .*|#    bash deploy/lock.sh|" deploy/requirements*.lock
echo "lock.sh: wrote deploy/requirements.lock ($(grep -c '==' deploy/requirements.lock) packages)" \
     "and deploy/requirements-bench.lock ($(grep -c '==' deploy/requirements-bench.lock))"

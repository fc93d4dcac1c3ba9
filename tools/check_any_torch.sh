#!/usr/bin/env bash
# "One wheel for any torch": installs the same built wheel into a fresh venv per torch
# version and runs the CPU rasterizer tests (tests/rasterizer) against the installed package.
#
#   tools/check_any_torch.sh WHEEL TORCH_VERSION [TORCH_VERSION...]
#
# PYTHON picks the base interpreter (default: python3). Each venv is removed afterwards
# (a CUDA build of torch with its libraries takes several GB).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 2 ] || [ ! -f "$1" ]; then
  echo "usage: $0 WHEEL TORCH_VERSION [TORCH_VERSION...] (WHEEL must exist: '${1:-}')" >&2
  exit 2
fi
wheel=$(realpath "$1")
shift
py=${PYTHON:-python3}

for version in "$@"; do
  venv=".ci-venv-torch-$version"
  rm -rf "$venv"
  start=$(date +%s)
  "$py" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --upgrade pip
  "$venv/bin/python" -m pip install -q "torch==$version" "$wheel[test]"
  # From outside the checkout, so that only the installed wheel can be imported.
  (cd "$venv" && bin/python -c "import gs3lam, torch, sys; from gs3lam import _C; \
    print('torch', torch.__version__, '| gs3lam', gs3lam.__version__, _C.backends(), \
    'from', gs3lam.__file__); sys.exit(0 if 'site-packages' in gs3lam.__file__ else 1)")
  "$venv/bin/gs3lam" --version
  # `pytest` (not python -m pytest): tests/ goes on sys.path, the repo root does not.
  OMP_NUM_THREADS=2 "$venv/bin/pytest" -q -p no:cacheprovider tests/rasterizer
  rm -rf "$venv"
  echo "torch $version: done in $(($(date +%s) - start)) s"
done

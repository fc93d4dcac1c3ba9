#!/usr/bin/env bash
# Builds the release artefacts from scratch and checks them.
#
#   tools/check_wheel.sh [OUT_DIR]        (default: dist)
#
# 1. `python -m build --sdist`: the sdist.
# 2. From that sdist, two wheels: GS3LAM_ENABLE_CUDA=OFF (CPU only) and AUTO (CUDA too when
#    nvcc is found; GS3LAM_CUDA_ARCHITECTURES narrows the GPU code, e.g. "86;90").
# 3. `auditwheel repair` gives each a manylinux tag and grafts OpenMP (libgomp), as it does for
#    every OpenMP wheel; tools/wheel_report.py then fails on any other external library.
#
# OUT_DIR/wheelhouse/ holds the release wheel (AUTO), OUT_DIR/wheelhouse-cpu/ the CPU-only one.
# PYTHON picks the interpreter (default: python); it needs pip and the registry.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-dist}
py=${PYTHON:-python}
scripts=$("$py" -c 'import sysconfig; print(sysconfig.get_path("scripts"))')
export PATH="$scripts:$PATH" # auditwheel repair calls patchelf

"$py" -m pip install -q build auditwheel patchelf
rm -rf "$out"
mkdir -p "$out"

seconds() { date +%s; }
t0=$(seconds)
"$py" -m build --sdist --outdir "$out" . >"$out/build-sdist.log" 2>&1
sdist=$(ls "$out"/gs3lam-*.tar.gz)
echo "sdist: $(basename "$sdist") $(du -k "$sdist" | cut -f1) KiB"

# name, GS3LAM_ENABLE_CUDA value
build_wheel() {
  local start
  start=$(seconds)
  GS3LAM_ENABLE_CUDA=$2 "$py" -m pip wheel -q --no-deps --no-cache-dir -w "$out/raw-$1" \
    "$sdist" >"$out/build-$1.log" 2>&1 || {
    tail -40 "$out/build-$1.log"
    exit 1
  }
  "$py" -m auditwheel repair -w "$out/$1" "$out"/raw-"$1"/*.whl >"$out/repair-$1.log" 2>&1 || {
    cat "$out/repair-$1.log"
    exit 1
  }
  echo "wheel $1 (GS3LAM_ENABLE_CUDA=$2): built and repaired in $(($(seconds) - start)) s"
}

build_wheel wheelhouse-cpu OFF
"$py" tools/wheel_report.py "$out"/wheelhouse-cpu/*.whl

build_wheel wheelhouse AUTO
expect=()
if command -v nvcc >/dev/null; then expect=(--expect-cuda); fi
"$py" tools/wheel_report.py "$out"/wheelhouse/*.whl "${expect[@]}"
"$py" -m auditwheel show "$out"/wheelhouse/*.whl
echo "release artefacts in $out/ ($(($(seconds) - t0)) s)"

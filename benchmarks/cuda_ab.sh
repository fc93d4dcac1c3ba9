#!/usr/bin/env bash
# A/B of builds on a CUDA machine, in one command: builds the baseline (A), this checkout (B)
# and any further source trees given (C, D, ...) side by side, times `gs3lam-bench raster` on
# each in interleaved rounds (so that all see the same host and clocks), the per-kernel times
# of each (profile_stages.py --kernels), with NCU=1 Nsight Compute on each one's forward blend,
# and last (the longest step, so that a run cut short by its time limit still has the
# measurements) the tests marked `cuda` on all but A (and on A with TEST_A=1).
#
#   git archive REV | (mkdir -p .device/base && tar -x -C .device/base)   # here: the baseline
#   bash benchmarks/cuda_ab.sh .device/base [.device/other ...]         # there
#
# Settings (environment): ROUNDS (3; 0: no bench), RES (1200x680), N (the bench's default
# counts), PROFILE_N (3000000; empty: no profile), TEST_A (0), TEST_B (1: the tests of B, C,
# ...), NCU (0: one launch of the forward blend at PROFILE_N or 3M per build, the detailed
# sections and warp stalls; where ncu is on the PATH), GS3LAM_CUDA_ARCHITECTURES (90), AB_WORK
# (/tmp/gs3lam-ab: the builds and their test folders).
# Results go to $OUT (the device machine's return folder) or bench_results/ab: six files at
# most (summary.txt; build, bench, tests, profile and ncu logs), each step appending as it
# ends, so a run cut off by its time limit still returns what it did.
set -uo pipefail
usage() { # [WHY]
  echo "usage: $0 BASELINE_SOURCE_DIR [SOURCE_DIR ...]: gs3lam source trees (e.g. from" \
    "git archive), four at most (with this checkout, five builds)${1:+; $1}" >&2
  exit 2
}
[ $# -ge 1 ] && [ $# -le 4 ] || usage
REPO=$(cd "$(dirname "$0")/.." && pwd)
# The builds: A the baseline, B this checkout, C, D, ... the further trees.
declare -A SRC=([B]=$REPO)
VARIANTS=(A B)
letters=(A C D E)
i=0
for dir in "$@"; do
  [ -f "$dir/pyproject.toml" ] || usage "$dir has no pyproject.toml"
  v=${letters[$i]}
  i=$((i + 1))
  SRC[$v]=$(cd "$dir" && pwd)
  [ "$v" = A ] || VARIANTS+=("$v")
done
RESULTS=${OUT:-$REPO/bench_results/ab}
WORK=${AB_WORK:-/tmp/gs3lam-ab}  # the builds and their test folders
mkdir -p "$RESULTS" "$WORK"
RESULTS=$(cd "$RESULTS" && pwd) WORK=$(cd "$WORK" && pwd)  # absolute: commands run elsewhere
SUMMARY=$RESULTS/summary.txt
RES=${RES:-1200x680} PROFILE_N=${PROFILE_N-3000000}  # PROFILE_N set but empty: no profile
export PYTHONUNBUFFERED=1 MAX_JOBS=${MAX_JOBS:-8}
note() { echo "$(date +%T) $*" | tee -a "$SUMMARY"; }
src_of() { echo "${SRC[$1]}"; }

# Each build goes to its own site folder, its tests to a copy of its source tree without the
# package; the commands run from there, so that the installed build, not a source, is imported.
build() {
  local v=$1 src
  src=$(src_of "$v")
  GS3LAM_ENABLE_CUDA=ON GS3LAM_CUDA_ARCHITECTURES="${GS3LAM_CUDA_ARCHITECTURES:-90}" \
    python -m pip install -q --no-build-isolation --no-deps --upgrade --target "$WORK/site$v" \
    "$src" >"$WORK/build$v.log" 2>&1
  local rc=$?
  # The source tree but its package (which would shadow the build), hidden folders (.git,
  # venvs) and outputs: the tests read benchmarks/, configs/, docs/ and more by their paths.
  rm -rf "$WORK/t$v" && mkdir -p "$WORK/t$v" &&
    tar -C "$src" --exclude='./.*' --exclude=./gs3lam --exclude=./build --exclude=./dist \
      --exclude=./_skbuild --exclude=./site --exclude=./bench_results --exclude=./outputs \
      -cf - . | tar -C "$WORK/t$v" -xf -
  return $rc
}
in_site() { # VARIANT COMMAND...: the command from the variant's test folder, on its build
  local v=$1
  shift
  (cd "$WORK/t$v" && PYTHONPATH="$WORK/site$v" "$@")
}

nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee -a "$SUMMARY"
declare -A pids
for v in "${VARIANTS[@]}"; do
  note "building $v (${SRC[$v]})"
  build "$v" &
  pids[$v]=$!
done
: >"$RESULTS/build.log"
failed=0
for v in "${VARIANTS[@]}"; do
  wait "${pids[$v]}"
  rc=$?
  cat "$WORK/build$v.log" >>"$RESULTS/build.log"
  note "built $v: rc=$rc"
  [ $rc -eq 0 ] || failed=1
done
[ $failed -eq 0 ] || exit 1
# What runs must be what was built: an editable install of gs3lam in this Python would shadow
# PYTHONPATH (its import hook comes first).
for v in "${VARIANTS[@]}"; do
  in_site $v python -c "import gs3lam, sys; from gs3lam import _C
if not gs3lam.__file__.startswith('$WORK/site$v/'):
    sys.exit(f'gs3lam imports from {gs3lam.__file__}, not the build in $WORK/site$v: '
             'uninstall the editable gs3lam of this Python or use another one')
if 'cuda' not in _C.backends(): sys.exit('the $v build has no CUDA backend')" 2>&1 | tee -a "$SUMMARY"
  [ "${PIPESTATUS[0]}" -eq 0 ] || exit 1
done

read -r -a n_args <<<"${N:+--n $N}"
for round in $(seq "${ROUNDS:-3}"); do
  for v in "${VARIANTS[@]}"; do
    echo "== $v round $round" >>"$RESULTS/bench.log"
    in_site $v timeout 180 python -m gs3lam.cli.bench raster --device cuda --res "$RES" \
      "${n_args[@]}" --peers --no-chart --json "$WORK/raster$v$round.json" >>"$RESULTS/bench.log" 2>&1
    note "bench $v round $round: exit $?"
    sed -n "/^== $v round $round\$/,\$p" "$RESULTS/bench.log" | grep -E "^gs3lam +[0-9,]+ +[0-9]+x[0-9]+" | sed "s/^/$v$round /" >>"$SUMMARY"
  done
done

if [ -n "$PROFILE_N" ]; then
  for v in "${VARIANTS[@]}"; do
    echo "== profile_stages on $v" >>"$RESULTS/profile.log"
    in_site $v timeout 120 python "$(src_of $v)/benchmarks/profile_stages.py" --n "$PROFILE_N" \
      --res "$RES" --kernels --json "$WORK/profile$v.json" >>"$RESULTS/profile.log" 2>&1
    note "profile $v: exit $?"
  done
fi
if [ "${NCU:-0}" = 1 ]; then
  # The lines of each report that summary.txt keeps.
  ncu_metrics="Duration|Issue Slots Busy|Warp Cycles Per Issued Instruction|Eligible Warps"
  ncu_metrics+=" Per Scheduler|Achieved Occupancy"
  for v in "${VARIANTS[@]}"; do
    echo "== ncu on $v" >>"$RESULTS/ncu.log"
    in_site $v timeout 200 ncu --clock-control none --set detailed --section WarpStateStats \
      --section SchedulerStats --section Occupancy --kernel-name regex:blend_forward \
      --launch-skip 2 --launch-count 1 python -m gs3lam.cli.bench raster --device cuda \
      --n "${PROFILE_N:-3000000}" --res "$RES" --warmup 1 --iters 1 --no-chart \
      --json "$WORK/ncu$v.json" >>"$RESULTS/ncu.log" 2>&1
    note "ncu $v: exit $?"
    sed -n "/^== ncu on $v\$/,\$p" "$RESULTS/ncu.log" | grep -E "^ +($ncu_metrics) " |
      sed "s/^ */$v /" >>"$SUMMARY"
  done
fi
tests=()
[ "${TEST_B:-1}" = 1 ] && tests+=("${VARIANTS[@]:1}")
[ "${TEST_A:-0}" = 1 ] && tests+=(A)
for v in "${tests[@]+"${tests[@]}"}"; do
  echo "== pytest -m cuda on $v" >>"$RESULTS/tests.log"
  in_site $v timeout 420 python -m pytest -m cuda -q -p no:cacheprovider -rfE tests >>"$RESULTS/tests.log" 2>&1
  note "tests $v: exit $?"
  tail -n 3 "$RESULTS/tests.log" >>"$SUMMARY"
done

note done

#!/usr/bin/env bash
# The speed report on a CUDA machine (issue 6): builds gs3lam with its CUDA backend (once; kept
# in .device/bench_build, which is not carried), then runs the gs3lam-bench stages asked for. Each step has its own
# time limit and log; a failed step does not stop the others.
#
#   bash benchmarks/cuda_report.sh            # raster slam fps (the default stages)
#   bash benchmarks/cuda_report.sh peers      # install and compile peer wheels (minutes)
#   bash benchmarks/cuda_report.sh raster     # again, now with the peers
#   bash benchmarks/cuda_report.sh ncu        # Nsight Compute on the blend kernels
#
# Stages: build (implied by the others), peers (pip-installs .device/bench/whl/*.whl and
# compiles gsplat's CUDA code on a tiny call: minutes), raster, slam, fps, ncu (the blend
# forward and backward of the box room at 300k and 3M Gaussians, one launch each, with the
# detailed sections and warp stalls; where ncu is on the PATH).
# Optional inputs, in the git-ignored folder .device/bench/ of the checkout:
#   whl/*.whl               peer wheels, e.g. gsplat-1.5.3-py3-none-any.whl
#   data/replica-office0/   the Replica office0 test data (4 frames, 1200x680)
# Results: bench_results/cuda (JSON, PNG, one log per step, summary.txt). Where $OUT is set
# (the device machine's return folder) they go there too, as report.tgz, with summary.txt
# and raster.json / raster.png beside it.
set -uo pipefail
REPO=$(cd "$(dirname "$0")/.." && pwd)
INPUTS=$REPO/.device/bench  # carried to the device: wheels and data
BUILD=$REPO/.device/bench_build  # made there, kept while the machine stays warm
SITE=$BUILD/site
RESULTS=${GS3LAM_REPORT_DIR:-$REPO/bench_results/cuda}
mkdir -p "$RESULTS" "$SITE"
export PYTHONUNBUFFERED=1 PYTHONPATH=$SITE MAX_JOBS=${MAX_JOBS:-16}
export TORCH_EXTENSIONS_DIR=$BUILD/torch_extensions
SUMMARY=$RESULTS/summary.txt
BENCH=(python -m gs3lam.cli.bench)
STAGES=("$@")
[ ${#STAGES[@]} -eq 0 ] && STAGES=(raster slam fps)

# step NAME SECONDS COMMAND...: runs outside the checkout (so that the installed gs3lam, not
# the source tree, is imported), logs to NAME.log and appends its tail to summary.txt.
step() {
  local name=$1 limit=$2
  shift 2
  echo "== $name: $*" | tee -a "$SUMMARY"
  (cd /tmp && timeout "$limit" "$@") >"$RESULTS/$name.log" 2>&1
  local rc=$?
  tail -n 40 "$RESULTS/$name.log" | tee -a "$SUMMARY"
  echo "== $name: exit $rc" | tee -a "$SUMMARY"
  return $rc
}
wants() { [[ " ${STAGES[*]} " == *" $1 "* ]]; }
built() { (cd /tmp && python -c "from gs3lam import _C; assert 'cuda' in _C.backends()") 2>/dev/null; }

nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv | tee -a "$SUMMARY"
if ! built; then
  step build 420 env GS3LAM_ENABLE_CUDA=ON \
    GS3LAM_CUDA_ARCHITECTURES="${GS3LAM_CUDA_ARCHITECTURES:-90}" \
    python -m pip install --no-build-isolation --no-deps --upgrade --target "$SITE" "$REPO" ||
    exit 1
fi
step check_build 60 python -c "import gs3lam, torch; from gs3lam import _C; \
print(gs3lam.__version__, _C.backends(), _C.cuda_architectures(), torch.cuda.get_device_name())" ||
  exit 1

if wants peers; then
  if compgen -G "$INPUTS/whl/*.whl" >/dev/null; then
    step peer_wheels 120 python -m pip install --no-index --no-deps --upgrade --target "$SITE" \
      "$INPUTS"/whl/*.whl
  fi
  # gsplat compiles its CUDA code on its first call: do that here, under its own limit.
  (cd /tmp && python -c "import gsplat") 2>/dev/null &&
    step gsplat_compile 540 python -c "import torch, gsplat; d = 'cuda'; \
r = gsplat.rasterization(torch.tensor([[0., 0., 2.]], device=d), \
torch.tensor([[1., 0, 0, 0]], device=d), torch.full((1, 3), .1, device=d), \
torch.full((1,), .5, device=d), torch.ones(1, 3, device=d), torch.eye(4, device=d)[None], \
torch.tensor([[[50., 0, 32], [0, 50., 24], [0, 0, 1]]], device=d), 64, 48); \
print('gsplat', gsplat.__version__, 'compiled; alpha sum', float(r[1].sum()))"
fi

if wants raster; then
  step raster 300 "${BENCH[@]}" raster --device cuda --json "$RESULTS/raster.json"
  step raster_aniso 150 "${BENCH[@]}" raster --device cuda --scales aniso --n 1000000 \
    --json "$RESULTS/raster_aniso.json"
fi

if wants ncu; then
  if command -v ncu >/dev/null; then
    for n in 300000 3000000; do
      for kernel in blend_forward blend_backward; do
        step "ncu_${kernel}_$n" 120 ncu --clock-control none --set detailed \
          --section WarpStateStats --section SchedulerStats --kernel-name "regex:$kernel" \
          --launch-count 1 "${BENCH[@]}" raster --device cuda --n $n --warmup 1 --iters 1 \
          --peers --no-chart --json "$RESULTS/ncu_raster.json"
      done
    done
  else
    echo "== ncu: not on the PATH, skipped" | tee -a "$SUMMARY"
  fi
fi

REPLICA=$INPUTS/data/replica-office0/office0
if wants slam; then
  step slam_demo 150 "${BENCH[@]}" slam demo --frames 10 --device cuda \
    --json "$RESULTS/slam_demo.json"
  if [ -d "$REPLICA" ]; then
    step slam_replica 200 "${BENCH[@]}" slam replica_office0 "data.root=$REPLICA" --frames 4 \
      --device cuda --json "$RESULTS/slam_replica.json"
  fi
fi

if wants fps; then
  step run_demo 200 python -m gs3lam.cli.run --config demo --output /tmp/run_demo \
    --device cuda --no-progress data.last_frame=29 &&
    step fps_demo 100 "${BENCH[@]}" fps /tmp/run_demo --device cuda \
      --json "$RESULTS/fps_demo.json"
  if [ -d "$REPLICA" ]; then
    step run_replica 240 python -m gs3lam.cli.run --config replica_office0 \
      --output /tmp/run_replica --device cuda --no-progress "data.root=$REPLICA" &&
      step fps_replica 100 "${BENCH[@]}" fps /tmp/run_replica --device cuda \
        --json "$RESULTS/fps_replica.json"
  fi
fi

if [ -n "${OUT:-}" ]; then
  tar czf "$OUT/report.tgz" -C "$RESULTS" .
  cp "$SUMMARY" "$OUT/"
  cp "$RESULTS"/raster.json "$RESULTS"/raster.png "$OUT/" 2>/dev/null
fi
echo "report in $RESULTS"

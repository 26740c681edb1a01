#!/bin/bash
# One device call (H100/H200, <= 10 min): issue 29's GPU numerics checks.
#   parity: studies/splat_parity.py (ours vs gsplat: 2D means, images, alpha, depth, gradients) at
#           N = 10k and 100k, two cameras, the Pallas and XLA compositors (KERNELS; the old copy:
#           KERNELS_OLD, default pallas).
#   time:   bench/splat.py --kernels pallas --gsplat, fwd / fwd+bwd at 10k and 100k (RGB + 16 + D).
# With OLD=DIR (a copy of an earlier commit's jaxemg/, bench/ and studies/ inside the repo, e.g.
# `git archive COMMIT jaxemg bench studies | tar -x -C _old`, carried; commits before studies/ existed
# hold splat_parity.py in bench/, which the parity part falls back to), each part also runs on that
# copy, alternating new / old, so the before / after numbers come from one machine and one process
# start each.
# Needs the wheels carried (WHL, default .whl; LEAN=1 bash bench/device_prep.sh whl). Results in
# $OUT (the device call's output folder; default runs/gpu_numerics in the repo); the wheels are
# installed into a fresh system temp folder (mktemp -d; SITE overrides).
# Usage: [OLD=_old] bash studies/gpu_numerics.sh [parity] [time]
set -u
SITE=${SITE:-$(mktemp -d)}
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" ${WHL:-.whl}/*.whl >/dev/null 2>&1
export PYTHONPATH=$SITE PYTHONUNBUFFERED=1 TORCH_CUDA_ARCH_LIST=9.0
ROOT=$PWD
OUT=${OUT:-runs/gpu_numerics}; mkdir -p "$OUT"; OUT=$(cd "$OUT" && pwd)
nvidia-smi --query-gpu=name --format=csv,noheader
trees=". ${OLD:-}"
for p in ${*:-parity time}; do
  echo "=== $p $(date +%T)"
  case $p in
    parity) for t in $trees; do (cd "$ROOT/$t" && tag=$( [ "$t" = . ] && echo new || echo old ) && \
              par=studies/splat_parity.py && { [ -f "$par" ] || par=bench/splat_parity.py; } && \
              timeout ${PARITY_S:-300} python3 "$par" --n ${PARITY_N:-10000,100000} \
              --kernels $( [ "$tag" = new ] && echo ${KERNELS:-pallas,xla} || echo ${KERNELS_OLD:-pallas} ) \
              --json "$OUT/parity_$tag.json" 2>&1 | tail -14); done ;;
    time)   for r in 1 2; do for t in $trees; do (cd "$ROOT/$t" && tag=$( [ "$t" = . ] && echo new || echo old ) && \
              echo "--- $tag run $r" && timeout ${TIME_S:-150} python3 bench/splat.py --n ${TIME_N:-10000,100000} --features 16 \
              --kernels pallas --gsplat --repeats ${REPEATS:-20} --json "$OUT/time_${tag}_$r.json" 2>&1 | tail -6); done; done ;;
  esac
done
echo "=== done $(date +%T)"

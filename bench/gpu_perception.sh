#!/bin/bash
# One device call (H100/H200, <= 10 min): the perception GPU measurements of issues 4 and 5.
#   splat_fit at 640x480 on the cached scenes, rasterizer vs gsplat, grounding timing at 640x480.
# Needs the wheels (WHL, default .whl; LEAN=1 bash bench/device_prep.sh gives a lean set) and .gl
# (EGL debs, see the device README) carried; .splatcache (cached views) is optional.
# Usage: bash bench/gpu_perception.sh [fit|splat|chunk|ground|pallas|fitp|groundp ...]
#   (default: fit splat ground); results in $OUT (the device call's output folder; default
#   runs/gpu_perception in the repo). The wheels go to a fresh system temp folder (mktemp -d; SITE
#   overrides); the EGL debs are unpacked into / (a bare device machine lacks libEGL: this script
#   is for the lent device, not a workstation).
#   chunk: the rasterizer with RasterConfig.slot_chunk=64 (compare with splat's dense rows).
#   pallas: splat with --kernels pallas,xla (the Triton kernels, and their difference to XLA);
#     PALLAS_ARGS adds options (e.g. --gsplat). fitp / groundp: fit / grounding with
#     RasterConfig.kernel=pallas (FIT_ARGS adds options to the fit, FIT_TAG to its json name).
set -u
SITE=${SITE:-$(mktemp -d)}
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" ${WHL:-.whl}/*.whl >/dev/null 2>&1
for f in .gl/*.deb; do dpkg -x "$f" /; done; ldconfig
export PYTHONPATH=$SITE:$PWD PYTHONUNBUFFERED=1 TORCH_CUDA_ARCH_LIST=9.0 MUJOCO_GL=egl
OUT=${OUT:-runs/gpu_perception}; mkdir -p "$OUT"; OUT=$(cd "$OUT" && pwd)
nvidia-smi --query-gpu=name --format=csv,noheader
parts=${*:-fit splat ground}
for p in $parts; do
  echo "=== $p $(date +%T)"
  case $p in
    fit)    timeout ${FIT_S:-150} python3 studies/splat_fit.py --width 640 --height 480 --cache .splatcache --json "$OUT/fit.json" 2>&1 | tail -25 ;;
    splat)  timeout ${SPLAT_S:-240} python3 bench/splat.py --n ${SPLAT_N:-10000,100000,300000} --gsplat --anchor --repeats ${REPEATS:-10} --json "$OUT/splat.json" 2>&1 | tail -30 ;;
    chunk)  timeout ${CHUNK_S:-120} python3 bench/splat.py --n ${CHUNK_N:-100000} --slot-chunk 64 --repeats ${REPEATS:-10} --json "$OUT/splat_chunk.json" 2>&1 | tail -12 ;;
    ground) timeout ${GROUND_S:-150} python3 studies/grounding.py --scenes ${SCENES:-1} --width ${GW:-640} --height ${GH:-480} \
              --jsonl "$OUT/ground.jsonl" --json "$OUT/ground.json" ${GROUND_ARGS:-} 2>&1 | tail -40 ;;
    pallas) timeout ${PALLAS_S:-240} python3 bench/splat.py --n ${PALLAS_N:-10000,100000,300000} --kernels ${KERNELS:-pallas,xla} \
              --repeats ${REPEATS:-10} --json "$OUT/splat_pallas.json" ${PALLAS_ARGS:-} 2>&1 | tail -30 ;;
    fitp)   timeout ${FIT_S:-150} python3 studies/splat_fit.py --width 640 --height 480 --cache .splatcache \
              --set raster.kernel=pallas --json "$OUT/fit_pallas${FIT_TAG:-}.json" ${FIT_ARGS:-} 2>&1 | tail -25 ;;
    groundp) timeout ${GROUND_S:-150} python3 studies/grounding.py --scenes ${SCENES:-1} --width ${GW:-640} --height ${GH:-480} \
              --set fit.raster.kernel=pallas --jsonl "$OUT/ground_pallas.jsonl" --json "$OUT/ground_pallas.json" \
              ${GROUND_ARGS:-} 2>&1 | tail -40 ;;
  esac
done
echo "=== done $(date +%T)"

#!/bin/bash
# One device call of the image rung (issue 31): install the carried wheels and EGL loaders, then
# studies/vla_image.py (demos rendered by 15 CPU workers with EGL, training on the GPU in scan
# blocks, trials by the workers), JSON into $OUT. Carry [".whl", ".gl"] (bench/device_prep.sh).
#   OUT=$OUT NAME=img48 bash studies/device_image.sh --set "policy.obs.image_size=(48,64)" \
#       --tasks banana_to_bowl --demos 200 --action-noise 0.01 --steps 24000 --batch 256 --shift 3 \
#       --cosine --ema 0.999 --eval-at 8000,16000 --trials 100 --seed0 500
# LIMIT (s, default 500) stops the study before the call's 10 minutes; it writes its JSON after
# every evaluation, so a stopped run keeps what it measured.
source "$(dirname "$0")/device_gl.sh"
timeout "${LIMIT:-500}" python3 studies/vla_image.py --config configs/policy_eval_cpu.py --workers 15 \
    --block 2000 --run-dir /tmp/${NAME:-img} --json "$OUT/${NAME:-img}.json" "$@" 2>&1 \
    | tr '\r' '\n' | grep -v "^step [0-9]*/[0-9]* loss" | tail -40
ls -la "$OUT"

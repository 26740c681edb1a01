#!/bin/bash
# One device call of issue 31's acceptance pipeline: demos with ground-truth cues for the tasks
# (15 EGL workers), stage 1 of the image VLA (studies/vla_image.py: demos on the GPU, scan
# blocks), stage 2 per injection mode (studies/vla_stage2.py, train.py's stage 2 in scan blocks on
# the device: the injector + action head on STAGE2 demos per task, frozen stage 1), closed-loop
# trials of every stage-2 run with ground-truth cues (studies/vla.py --workers 15), results into $OUT (trials as JSONL while they finish, so a
# call that runs out of time keeps what it measured). Carry [".whl", ".gl"].
#   OUT=$OUT bash studies/device_vla.sh
# Settings (environment; defaults = the 48x64 recipe of docs/results.md "Image rung, third look"):
#   TASKS (the paper's four), DEMOS 100 per task, SIZE "(48,64)", SHIFT 4, S1_STEPS 24000,
#   BATCH 256, STAGE2 10 demos per task, S2_STEPS 5000, MODES "last5" ("" = stage 1 only),
#   TRIALS 100, SEED0 500, S1_TRIALS 0 (stage-1 trials per task), TRIAL_TASKS (the stage-2 trials'
#   tasks; default TASKS), RUNS runs/dv (work directory, kept while the machine is),
#   LIMIT 570 (s: every phase stops by then; what finished is in $OUT),
#   REUSE (a runs.tgz of an earlier call, carried: its stage 1 and stage-2 runs are used, not
#   retrained; only STAGE2 demos per task are rendered, for the stage-2 runs still to train;
#   RENDER overrides that count), DEMOS_DIR ($RUNS/demos; demos already there, e.g. from an earlier
#   call on the same warm machine, are used, not rendered again), KEEP (1: the stage-1, cue-pass
#   and stage-2 runs already in $RUNS from an earlier call on this warm machine are used, not
#   retrained), S1_SAVE (comma-separated stage-1
#   steps that also write a checkpoint, so a stage 1 cut by LIMIT leaves its latest one), S1_LIMIT
#   (s: stage 1 runs at most this long, leaving time for stage 2 and trials from its latest checkpoint),
#   CUES ("oracle": the cue sources each stage-2 run is tried with, studies/vla.py's CUE_SOURCES;
#   a run with cues c other than oracle is labelled MODE_c), GROUND_ARGS (extra studies/vla.py
#   arguments, e.g. "--ground-size 48x64 --ground-iterations 60" for the Gaussian-field cues),
#   S1_SET (extra stage-1 config overrides, e.g. "--set policy.expert.width=128"; stage 2 takes the
#   network from the stage-1 run), CUE_STEPS (a cue-aware pass between stage 1 and stage 2:
#   studies/vla_stage2.py training every parameter with injection CUE_MODE (default last5) on the
#   DEMOS demos per task with ground-truth cues, CUE_STEPS x BATCH, image + cue shift SHIFT, into
#   $RUNS/s1c; stage 2 then continues from it, so MODES must be CUE_MODE), TRAIN_CUES ("oracle":
#   the cue pass and stage 2 train on the live ground-truth cues; "oracle_static": on the ground
#   truth in the Gaussian field's format, added to the demos by
#   `python -m jaxemg.trials.field_cues --source oracle_static` in STATIC_WORKERS (12) processes
#   beside stage 1, log $OUT/static_cues.log; trained as stage2_cues=field).
# The stage-1 and stage-2 run directories (no demos) come back as $OUT/runs.tgz (~3 MB each; in
# 15 MiB parts runs.tgz.part_* when larger).
set -o pipefail
TASKS=${TASKS:-banana_to_bowl,cluttered_banana_to_bowl,bottle_to_basket,ordered_into_bowl}
SIZE=${SIZE:-"(48,64)"}
H=$(echo "$SIZE" | tr -d '()' | cut -d, -f1); W=$(echo "$SIZE" | tr -d '()' | cut -d, -f2)
RUNS=${RUNS:-runs/dv}
mkdir -p "$RUNS"
source "$(dirname "$0")/device_gl.sh"
T0=$(date +%s)
stamp() { echo "[$(( $(date +%s) - T0 )) s] $*"; }
left() { local l=$(( ${LIMIT:-570} - $(date +%s) + T0 )); echo $(( l > 1 ? l : 1 )); }   # s left of LIMIT
quiet() { tr '\r' '\n' | grep -v -E "kept, [0-9]+ failed|^step [0-9]+/[0-9]+ loss|^\[#* *\] [0-9]+/" | tail -${1:-30}; }

NDEMOS=${DEMOS:-100}
DEMOS_DIR=${DEMOS_DIR:-$RUNS/demos}
if [ -n "$REUSE" ]; then
    tar xzf "$REUSE" -C "$RUNS" && stamp "reused $(ls "$RUNS" | tr '\n' ' ')"
    NDEMOS=${STAGE2:-10}
fi
NDEMOS=${RENDER:-$NDEMOS}
if [ -f "$DEMOS_DIR/summary.json" ]; then
    stamp "demos: those in $DEMOS_DIR"
else
    stamp "demos"
    timeout "$(left)" python3 -m jaxemg.sim.demos --tasks "$TASKS" --num "$NDEMOS" --height "$H" --width "$W" --cues \
        --action-noise 0.01 --workers 15 --out "$DEMOS_DIR" 2>&1 | quiet 8
fi
cp "$DEMOS_DIR/summary.json" "$OUT/demos_summary.json"
S2_CUES=""
STATIC_PID=""
if [ "${TRAIN_CUES:-oracle}" = oracle_static ]; then
    # beside stage 1 (which trains on the images only, on the GPU): the field_cues workers render
    # on the CPUs + EGL; the cue pass waits for them. Files are replaced atomically (a .tmp name
    # that no *.npz glob sees), so stage 1 reads each demo whole, with or without the new arrays.
    stamp "static ground-truth cues in the field's format (in the background)"
    ( T1=$(date +%s); timeout "$(left)" python3 -m jaxemg.trials.field_cues "$DEMOS_DIR" --tasks "$TASKS" \
        --source oracle_static --workers ${STATIC_WORKERS:-12} > "$OUT/static_cues.log" 2>&1
      echo "static cues: rc $? in $(( $(date +%s) - T1 )) s" >> "$OUT/static_cues.log" ) &
    STATIC_PID=$!
    S2_CUES="--set stage2_cues=field"
fi
wait_static() { [ -n "$STATIC_PID" ] && { stamp "waiting for the static cues"; wait "$STATIC_PID"; tail -1 "$OUT/static_cues.log"; STATIC_PID=""; }; }

stamp "stage 1"
[ -n "$REUSE$KEEP" ] && [ -d "$RUNS/s1/checkpoints" ] || { rm -rf "$RUNS/s1"; L=$(left); [ -n "$S1_LIMIT" ] && [ "$S1_LIMIT" -lt "$L" ] && L=$S1_LIMIT
    timeout "$L" python3 studies/vla_image.py --config configs/policy_eval_cpu.py --set "policy.obs.image_size=$SIZE" ${S1_SET:-} \
    --tasks "$TASKS" --demos-dir "$DEMOS_DIR" --demos "${DEMOS:-100}" --steps "${S1_STEPS:-24000}" \
    --eval-at "${S1_SAVE:-}" --block 2000 --batch "${BATCH:-256}" --shift "${SHIFT:-4}" --cosine --ema 0.999 --trials "${S1_TRIALS:-0}" \
    --seed0 "${SEED0:-500}" --workers 15 --run-dir "$RUNS/s1" --json "$OUT/stage1.json" 2>&1 | quiet 20; }

INIT=$RUNS/s1
wait_static
if [ -n "$CUE_STEPS" ]; then
    stamp "cue pass"
    INIT=$RUNS/s1c
    [ -n "$REUSE$KEEP" ] && [ -f "$RUNS/s1c/stage2.json" ] || { rm -rf "$RUNS/s1c"
    timeout "$(left)" python3 studies/vla_stage2.py --config configs/policy_eval_cpu.py --set "demos_dir=$DEMOS_DIR" \
        --set stage=2 --set "init_from=$RUNS/s1" --set "tasks=($TASKS,)" --set "policy.injector.injected=${CUE_MODE:-last5}" \
        --set "stage2_demos=${DEMOS:-100}" --set "steps=$CUE_STEPS" --set "batch_size=${BATCH:-256}" \
        --set "stage2_trainable=(*,)" $S2_CUES --shift "${SHIFT:-4}" --block 2000 --run-dir "$RUNS/s1c" 2>&1 | quiet 8
    cp "$RUNS/s1c/stage2.json" "$OUT/cue_pass.json" 2>/dev/null; }
fi

METHODS=""
for m in ${MODES-last5}; do
    for c in ${CUES:-oracle}; do
        if [ "$c" = oracle ]; then METHODS="$METHODS --method $m=$RUNS/s2_$m"; else METHODS="$METHODS --method ${m}_$c=$RUNS/s2_$m@$c"; fi
    done
    stamp "stage 2 $m"
    [ -n "$REUSE$KEEP" ] && [ -f "$RUNS/s2_$m/stage2.json" ] && continue     # a finished run
    rm -rf "$RUNS/s2_$m"
    timeout "$(left)" python3 studies/vla_stage2.py --config configs/policy_eval_cpu.py --set "demos_dir=$DEMOS_DIR" \
        --set stage=2 --set "init_from=$INIT" --set "tasks=($TASKS,)" --set "policy.injector.injected=$m" \
        --set "stage2_demos=${STAGE2:-10}" --set "steps=${S2_STEPS:-5000}" $S2_CUES --run-dir "$RUNS/s2_$m" 2>&1 | quiet 5
done
# each run's latest checkpoint only (~3 MB a run; a file that comes back holds at most 16 MiB)
for r in "$RUNS"/s1 "$RUNS"/s1c "$RUNS"/s2_*; do
    [ -d "$r/checkpoints" ] && ls "$r/checkpoints" | sort -n | head -n -1 | sed "s|^|$r/checkpoints/|" | xargs -r rm -rf
done
(cd "$RUNS" && tar czf "$OUT/runs.tgz" --exclude=demos s1 s1c s2_* 2>/dev/null)
# a file that comes back holds at most 16 MiB: larger archives (a width-128 expert's) in 15 MiB
# parts, joined here by `cat runs.tgz.part_* > runs.tgz`
if [ "$(stat -c %s "$OUT/runs.tgz")" -gt 16000000 ]; then
    split -b 15M "$OUT/runs.tgz" "$OUT/runs.tgz.part_" && rm "$OUT/runs.tgz"
fi

[ -n "$METHODS" ] && stamp "trials" && timeout "$(left)" python3 studies/vla.py $METHODS --tasks "${TRIAL_TASKS:-$TASKS}" --trials "${TRIALS:-100}" --seed0 "${SEED0:-500}" --workers 15 \
    ${GROUND_ARGS:-} --jsonl "$OUT/trials.jsonl" --json "$OUT/trials.json" 2>&1 | quiet 20
stamp "done"
ls -la "$OUT"

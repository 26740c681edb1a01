"""How close each ground-truth cue format is to the Gaussian field's cues on the same frames.

For scene seeds ``--seed0 ..`` of a task: the scripted expert's episode (no images), the field of
the trials (:class:`jaxemg.trials.gaussian_cues.GaussianCueSource`, 4 active views) grounded at
its first arm pose, then at every ``--every``-th step the cue fields of the current pick from
the field, from the live ground truth (``"oracle"``, :func:`jaxemg.sim.oracle_cues.cue_fields`)
and from the ground truth in the field's format (``"oracle_static"``,
:class:`jaxemg.trials.static_cues.StaticOracleCueSource`). Per format and channel: IoU with the
field's mask (channels thresholded at 0.5) for heatmap / occupancy / alpha, mean absolute
difference of P_t on pixels both cover, and the r_t distance (m). Tuning seeds (< 10000).

  MUJOCO_GL=egl python studies/cue_agreement.py --task cluttered_banana_to_bowl --scenes 3 --json runs/cues.json
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import hw_size, machine, machine_line, table, write_json  # noqa: E402
from jaxemg.sim import expert as E  # noqa: E402
from jaxemg.sim import oracle_cues as SC  # noqa: E402
from jaxemg.sim import task_scene as TS  # noqa: E402
from jaxemg.trials.gaussian_cues import GaussianCueConfig, GaussianCueSource  # noqa: E402
from jaxemg.trials.static_cues import StaticOracleCueSource  # noqa: E402

MASKS = ("heatmap", "occupancy", "alpha")


def agreement(ref: dict, other: dict) -> dict:
    """IoU per mask channel, P_t mean |diff| where both have surface, r_t distance (m)."""
    out = {}
    for k in MASKS:
        a, b = ref[k] > 0.5, other[k] > 0.5
        out[k] = float((a & b).sum() / max((a | b).sum(), 1))
    both = (ref["alpha"] > 0.5) & (other["alpha"] > 0.5)
    out["pca"] = float(np.abs(ref["pca"] - other["pca"])[both].mean()) if both.any() else float("nan")
    out["pose_m"] = float(np.linalg.norm(ref["pose"][:3] - other["pose"][:3]))
    return out


def scene_rows(task: str, seed: int, size: tuple[int, int], every: int, gcfg: GaussianCueConfig) -> list[dict]:
    ep = E.run_episode(task, seed, E.ScriptedExpertConfig(image_size=(0, 0)))
    scene = TS.build_task_scene(task, seed)
    d = mujoco.MjData(scene.model)
    scene.reset(d)
    q0 = d.qpos[scene.arm_qpos].copy()
    field = GaussianCueSource(scene, d, q0, size, "active", gcfg)
    static = StaticOracleCueSource(scene, d, q0, size)
    rows = []
    with SC.SegmentationCues(scene, *size) as seg:
        for t in range(0, ep.length, every):
            k = SC.current_pick_at(scene, ep.first_placed, t)
            q = ep.qpos[t].astype(np.float64)
            d.qpos[scene.arm_qpos] = q                          # the recorded arm, the objects as at t
            for o, pose in zip(scene.objects, ep.object_poses[t]):
                d.qpos[o.qpos_adr:o.qpos_adr + 7] = pose        # free body: qpos = body position + wxyz
            mujoco.mj_kinematics(scene.model, d)
            ref = field.render(q, k)
            tm, om, cm = seg.render(d, k)
            live = SC.cue_fields(tm, om, cm, SC.target_pose(scene, scene.object_center(d, k))[0])
            rows.append({"seed": seed, "t": t, "oracle": agreement(ref, live),
                         "oracle_static": agreement(ref, static.render(q, k))})
    static.close()
    return rows


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="cluttered_banana_to_bowl")
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--seed0", type=int, default=500, help="first scene seed (tuning seeds < 10000)")
    ap.add_argument("--size", type=hw_size, default=(48, 64), help="HxW of the cue images")
    ap.add_argument("--every", type=int, default=20, help="steps between compared frames")
    ap.add_argument("--iterations", type=int, default=60, help="fit iterations of the field")
    ap.add_argument("--json", default="", help="write rows and means here")
    args = ap.parse_args(argv)
    gcfg = GaussianCueConfig(fit_size=tuple(args.size), iterations=args.iterations)
    rows = [r for s in range(args.seed0, args.seed0 + args.scenes) for r in scene_rows(args.task, s, args.size,
                                                                                        args.every, gcfg)]
    keys = MASKS + ("pca", "pose_m")
    means = {f: {k: float(np.nanmean([r[f][k] for r in rows])) for k in keys} for f in ("oracle", "oracle_static")}
    mach = machine()
    print(machine_line(mach))
    print(table(["format vs the field"] + [f"{k} IoU" for k in MASKS] + ["P_t mean abs diff", "r_t distance m"],
                [[f] + [f"{m[k]:.2f}" for k in MASKS] + [f"{m['pca']:.2f}", f"{m['pose_m']:.3f}"]
                 for f, m in means.items()]))
    out = {"machine": mach, "args": vars(args) | {"size": list(args.size)}, "frames": len(rows), "means": means, "rows": rows}
    write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()

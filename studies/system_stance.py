"""Can the arm do the task from the paper's stance? The stance rule of the grounding, applied from a
waypoint in front of the table, tried with the scripted expert in the mobile scenes (issue 32).

Per scene (``--task``, seeds ``--seed0 ..``): the base stands at the scene's waypoint
(:attr:`jaxemg.sim.mobile_scene.MobileScene.waypoint`: ``--back`` m behind the layout stance, the
pose the welded tasks' table was laid out for, facing the table, with a navigation error of up to
``--jitter`` m and ``--jitter-yaw`` rad, uniform, seeded per scene);
the stance (x*, y*, psi*) of :func:`jaxemg.robot.stance.stance_in_world` from there with the
simulator's first pick position (the ground truth, so the grounding's own error is not in it)
and each ``--offsets`` pair (d_x, d_y) m (``--anchors midpoint``: the rule applied to the
midpoint of the pick and the container instead, at the pick's height); the scripted expert then runs with the base placed and
held at that stance by the rule switch (:func:`jaxemg.system.mobile_expert.run_mobile_episode`),
and at the layout stance for reference. Prints, per offsets: the stance's distance from the
layout stance, trunk-in-table stances (the trunk's box overlapping the table top), expert
success with Wilson intervals and the expert's failures (no IK solution = out of reach).

  PYTHONPATH=. python studies/system_stance.py --export EXPORT_DIR --task banana_to_bowl \\
      --seeds 50 --offsets 0.35,0.20 0.28,0.10 --json stance.json

``--export``: any posture export (``python -m jaxemg.export RUN_DIR``); the rule switch uses only
its manifest. Seeds: tuning seeds below 10000 (docs/decisions.md, "Seeds").
"""
from __future__ import annotations

import argparse
import math
import os
import sys

import mujoco
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench._common import machine, machine_line, write_json  # noqa: E402
from jaxemg.robot.stance import stance_in_world  # noqa: E402
from jaxemg.sim.expert import ExpertError  # noqa: E402
from jaxemg.sim.geometry_np import yaw_quat  # noqa: E402
from jaxemg.sim.mobile_scene import MobileSceneConfig, build_mobile_scene  # noqa: E402
from jaxemg.stats import wilson  # noqa: E402
from jaxemg.system.mobile_expert import run_mobile_episode  # noqa: E402
from jaxemg.system.posture_driver import PostureExport  # noqa: E402

TRUNK_HALF = (0.1881, 0.0468)
"""(x, y) half-extents of the Go2 trunk box (``base_box``), m."""


def trunk_in_table(pose, table_box) -> bool:
    """Whether the trunk's box at ``pose`` (x, y, yaw) overlaps the table top's rectangle (its
    corners or the table's corners inside the other: a separating-axis test on two rectangles)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    hx, hy = TRUNK_HALF
    corners = np.array([[pose[0] + c * a - s * b, pose[1] + s * a + c * b] for a in (-hx, hx) for b in (-hy, hy)])
    (x0, x1), (y0, y1) = table_box
    table = np.array([[x, y] for x in (x0, x1) for y in (y0, y1)])
    for axis in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([c, s]), np.array([-s, c])):
        a, b = corners @ axis, table @ axis
        if a.max() < b.min() or b.max() < a.min():
            return False
    return True


def run_scene(task: str, seed: int, export: PostureExport, offsets, args) -> dict:
    """One scene's row: the waypoint, per offsets the stance and the expert's result there, and the
    expert at the layout stance."""
    cfg = MobileSceneConfig(start_mode="stand", waypoint_back=args.back, waypoint_error=(args.jitter, args.jitter_yaw))
    ms = build_mobile_scene(task, seed, cfg)
    first = next(k for k, o in enumerate(ms.scene.objects) if o.role == "pick")
    d = mujoco.MjData(ms.model)
    ms.reset(d)
    target = ms.scene.object_center(d, first)
    wp = ms.waypoint
    row = {"seed": seed, "waypoint": wp.tolist(), "target": target.tolist(), "stances": {}}
    poses = {"layout": np.asarray(ms.layout_stance, np.float64)}
    place = np.asarray(ms.scene.container.pos, np.float64)
    anchors = {"target": target, "midpoint": np.r_[(target[:2] + place[:2]) / 2, target[2]]}
    for anchor in args.anchors:
        for dx, dy in offsets:
            s = stance_in_world(anchors[anchor], np.array([wp[0], wp[1], 0.0]), np.asarray(yaw_quat(float(wp[2]))),
                                dx, dy)
            tag = "" if anchor == "target" else f"{anchor} "
            poses[f"{tag}{dx:g},{dy:g}"] = np.array([float(s.x), float(s.y), float(s.psi)])
    for label, pose in poses.items():
        r = {"pose": pose.tolist(), "from_layout_m": float(np.hypot(*(pose[:2] - ms.layout_stance[:2]))),
             "trunk_in_table": trunk_in_table(pose, ms.table_box)}
        if r["trunk_in_table"]:
            r.update(success=False, failure="trunk in table")
        else:
            try:
                ep, hold = run_mobile_episode(task, seed, export, config=cfg, pose=pose)
                r.update(success=bool(ep.success), failure="" if ep.success else "not placed", fell=bool(hold.fell))
            except ExpertError as e:
                r.update(success=False, failure="no IK" if "IK" in str(e) else str(e)[:60])
        row["stances"][label] = r
    return row


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    for label in rows[0]["stances"]:
        rs = [r["stances"][label] for r in rows]
        k, n = sum(r["success"] for r in rs), len(rs)
        lo, hi = wilson(k, n)
        fails: dict[str, int] = {}
        for r in rs:
            if not r["success"]:
                fails[r["failure"]] = fails.get(r["failure"], 0) + 1
        out.append({"stance": label, "n": n, "success": k, "lo": lo, "hi": hi,
                    "trunk_in_table": sum(r["trunk_in_table"] for r in rs),
                    "from_layout_m": float(np.median([r["from_layout_m"] for r in rs])), "failures": fails})
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--export", required=True, help="a posture export directory (its manifest: the rule switch)")
    p.add_argument("--task", default="banana_to_bowl")
    p.add_argument("--seeds", type=int, default=50)
    p.add_argument("--seed0", type=int, default=0, help="first scene seed (tuning seeds < 10000)")
    p.add_argument("--offsets", nargs="+", default=["0.35,0.20"], help="d_x,d_y pairs, m (the paper's 0.35,0.20)")
    p.add_argument("--back", type=float, default=0.35, help="waypoint distance behind the layout stance, m")
    p.add_argument("--jitter", type=float, default=0.05, help="waypoint position error (uniform +-), m")
    p.add_argument("--jitter-yaw", type=float, default=0.15, help="waypoint heading error (uniform +-), rad")
    p.add_argument("--anchors", nargs="+", default=["target"], choices=("target", "midpoint"),
                   help="the point the rule is applied to: the first pick (the paper's) or the midpoint of the "
                        "pick and the container (at the pick's height)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    try:
        offsets = [tuple(float(v) for v in o.split(",")) for o in args.offsets]
        assert all(len(o) == 2 for o in offsets)
    except (ValueError, AssertionError):
        raise SystemExit(f"--offsets: expected d_x,d_y pairs, got {args.offsets}") from None
    export = PostureExport.load(args.export, "rule_switch")
    rows = []
    for i, seed in enumerate(range(args.seed0, args.seed0 + args.seeds)):
        rows.append(run_scene(args.task, seed, export, offsets, args))
        print(f"[{i + 1}/{args.seeds}] seed {seed}: " + ", ".join(
            f"{k} {'ok' if r['success'] else r['failure']}" for k, r in rows[-1]["stances"].items()), flush=True)
    summary = summarize(rows)
    print(machine_line(machine()))
    print("| stance | n | expert success [95 % CI] | trunk in table | median distance from layout stance, m | failures |")
    print("|---|---|---|---|---|---|")
    for s in summary:
        print(f"| {s['stance']} | {s['n']} | {100 * s['success'] / s['n']:.0f} % [{100 * s['lo']:.0f}, {100 * s['hi']:.0f}] "
              f"| {s['trunk_in_table']} | {s['from_layout_m']:.2f} | {s['failures']} |")
    blob = {"machine": machine(), "task": args.task, "seed0": args.seed0, "args": vars(args), "summary": summary,
            "rows": rows}
    write_json(args.json, blob)
    return blob


if __name__ == "__main__":
    main()

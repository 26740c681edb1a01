"""How much of the true target surface the wrist views see: active vs random views, per grid.

A cheap check of the view planner that needs no fit: for each clutter scene of
``studies/grounding.py`` (same base, same first view, same oracle CLIP map), the planned views
(``plan_views``, "active") and ``views.num_views`` random IK-feasible candidates of the same
plan ("random", the pipeline's ``random_plan`` with the scene seed, as ``studies/grounding.py``
draws them) are rendered; coverage = the fraction of the *reachable* target surface that the
first view and the chosen views see together.

Surface: the world points of the target's pixels (instance masks of the renders), binned into
``--voxel`` cubes. Reachable surface: the voxels seen by the first view or by any IK-feasible
pose of a dense reference grid (azimuth -60..60 deg step 10, elevation 5..60 deg step 5,
distance 0.15-0.35 m step 0.05, about the true target centre), so that 1.0 means "everything
the arm could show". Grids: ``--grid NAME=JSON`` with ViewPlanConfig fields (azimuths_deg,
elevations_deg, distances, lambdas, ...); "default" = ViewPlanConfig().

  MUJOCO_GL=egl PYTHONPATH=. python studies/view_coverage.py --scenes 30 \
      --grid 'el15={"azimuths_deg": [-40,-30,-20,-10,0,10,20,30,40], "elevations_deg": [15,20,25,30], "distances": [0.15,0.25,0.35]}'

Prints one line per scene (feasible candidates and coverage per grid and mode) and a table:
mean coverage, and in how many scenes active sees more / less than random. Coverage is a
proxy: what the acceptance asks is localization error (``studies/grounding.py``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import machine, machine_line, table, write_json  # noqa: E402
from studies.grounding import BASE_BACK, oracle_config, robot_setup, scene_config  # noqa: E402
from jaxemg import config as C  # noqa: E402
from jaxemg.features.oracle import OracleFeatures, text_embedding  # noqa: E402
from jaxemg.grounding import active_views as AV  # noqa: E402
from jaxemg.grounding.config import GroundingConfig, ViewPlanConfig  # noqa: E402
from jaxemg.grounding.pipeline import random_plan  # noqa: E402
from jaxemg.sim import render as R  # noqa: E402
from jaxemg.sim import scenes as S  # noqa: E402

REFERENCE = ViewPlanConfig(azimuths_deg=tuple(np.arange(-60.0, 61.0, 10.0)),
                           elevations_deg=tuple(np.arange(5.0, 61.0, 5.0)),
                           distances=(0.15, 0.2, 0.25, 0.3, 0.35))
"""Dense grid whose IK-feasible poses define the reachable surface."""


def surface_voxels(views, instance: int, voxel: float) -> set:
    """Voxel keys (integer triples) of the world points of ``instance``'s pixels in ``views``."""
    out = set()
    for i in range(views.num_views):
        p = np.asarray(views.points[i])[np.asarray(views.masks[i]) == instance]
        out |= set(map(tuple, np.floor(p / voxel).astype(np.int64)))
    return out


def parse_grid(spec: str) -> tuple[str, ViewPlanConfig]:
    """"NAME=JSON" -> (NAME, ViewPlanConfig with those fields; lists become tuples)."""
    name, sep, body = spec.partition("=")
    if not sep or not name:
        raise ValueError(f"--grid: expected NAME=JSON, got {spec!r}")
    try:
        fields = json.loads(body) if body.strip() else {}
    except json.JSONDecodeError as e:
        raise ValueError(f"--grid {name}: not JSON ({e})") from e
    known = {f for f in ViewPlanConfig.__dataclass_fields__}
    bad = sorted(set(fields) - known)
    if bad:
        raise ValueError(f"--grid {name}: unknown ViewPlanConfig field(s) {bad}; known: {sorted(known)}")
    cfg = ViewPlanConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
    return name, cfg.validate()


def scene_coverage(seed: int, grids: dict, width: int, height: int, voxel: float,
                   grounding: GroundingConfig = GroundingConfig(), base_back: float = BASE_BACK) -> dict:
    """{"reachable": voxels, "first": coverage, grid: {"feasible": n, "active": c, "random": c}}."""
    sc = S.make_tabletop_scene(seed, scene_config("clutter", seed))
    base_pos, base_quat, q0, T1 = robot_setup(sc, base_back)
    oracle = OracleFeatures(oracle_config(width, None, 0.0))
    e_pos = jnp.asarray(text_embedding(sc.target.class_name), jnp.float32)
    e_neg = jnp.stack([jnp.asarray(text_embedding(n), jnp.float32) for n in grounding.negatives])
    with R.ViewRenderer(sc, width, height) as r:
        first = r.render(T1[None])
        seen_first = surface_voxels(first, sc.target_id, voxel)
        T_ref, _ = AV.candidate_poses(sc.target_pos, base_pos, REFERENCE)
        ik = AV.camera_ik(T_ref, q0, base_pos, base_quat, REFERENCE)
        feas = np.flatnonzero(np.asarray(ik.feasible))
        reach = set(seen_first)
        for j in range(0, len(feas), 64):
            reach |= surface_voxels(r.render(np.asarray(ik.T_cw)[feas[j:j + 64]].astype(np.float64)),
                                    sc.target_id, voxel)
        n = max(len(reach), 1)
        out = {"seed": seed, "target": sc.target.class_name, "reachable": len(reach), "first": len(seen_first) / n}
        clip = oracle.extract(first).clip
        for name, cfg in grids.items():
            plan = AV.plan_views(first, clip, e_pos, e_neg, q0, base_pos, base_quat, cfg, grounding)
            picks = {"active": np.asarray(plan.T_cw)[np.asarray(plan.ok)],
                     "random": random_plan(plan, cfg.num_views, seed)[0]}
            row = {"feasible": int(plan.num_feasible)}
            for mode, T in picks.items():
                seen = set(seen_first)
                if len(T):
                    seen |= surface_voxels(r.render(np.asarray(T, np.float64)), sc.target_id, voxel)
                row[mode] = len(seen & reach) / n
            out[name] = row
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=5, help="clutter scenes, seeds 0..N-1")
    ap.add_argument("--grid", action="append", default=[], metavar="NAME=JSON",
                    help="candidate grid (ViewPlanConfig fields as JSON); 'default' is always included")
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--voxel", type=float, default=0.005, help="surface voxel edge, m")
    ap.add_argument("--base-back", type=float, default=BASE_BACK,
                    help="base stand-off behind the target along world x, m (studies.grounding.robot_setup)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.scenes < 1:
        ap.error("--scenes must be >= 1")
    try:
        grids = dict([("default", ViewPlanConfig())] + [parse_grid(g) for g in args.grid])
    except (ValueError, C.ConfigError) as e:
        ap.error(str(e))
    recs = []
    for seed in range(args.scenes):
        rec = scene_coverage(seed, grids, args.width, args.height, args.voxel, base_back=args.base_back)
        recs.append(rec)
        print(f"seed {seed:3d} {rec['target']:10s} reachable {rec['reachable']:5d} first {rec['first']:.2f} | " +
              " | ".join(f"{g}: feasible {rec[g]['feasible']:3d} active {rec[g]['active']:.2f} "
                         f"random {rec[g]['random']:.2f}" for g in grids), flush=True)
    rows = []
    for g, cfg in grids.items():
        a = np.array([r[g]["active"] for r in recs])
        b = np.array([r[g]["random"] for r in recs])
        nf = np.array([r[g]["feasible"] for r in recs])
        rows.append([g, len(AV.candidate_poses(np.zeros(3), None, cfg)[0]), f"{np.median(nf):.0f}",
                     f"{a.mean():.3f}", f"{b.mean():.3f}", int(np.sum(a > b + 1e-9)), int(np.sum(a < b - 1e-9))])
    m = machine()
    print()
    print(machine_line(m))
    print(f"{args.width}x{args.height}, {args.scenes} clutter scenes, base {args.base_back:.2f} m back, voxel {100 * args.voxel:.1f} cm; coverage = "
          "fraction of the reachable target surface seen by the first view + the chosen views")
    print(table(["grid", "candidates", "median feasible", "active coverage", "random coverage",
                 "active > random", "active < random"], rows))
    out = {"machine": m, "args": vars(args), "grids": {g: C.to_dict(c) for g, c in grids.items()}, "scenes": recs}
    write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()

"""Grounding on generated scenes with ground truth: error, success, false detections, stage times.

For each setting and ``--scenes`` seeded scenes, a Go2 stands at the table (base ``BASE_BACK``
behind the target, facing +x, standing height; :func:`robot_setup`), its wrist camera takes a
first view of the target from the robot side (camera IK of a look-at pose), and ``jaxemg.grounding.pipeline.ground`` runs the instruction "pick up
the <target class>" with the simulation oracle (CLIP fooled by the photo display:
``OracleConfig.photo_depicts``) in three view modes: "active" (4 planned views), "single" (the
first view only) and "random" (4 random IK-feasible candidates). Captures render the planned
camera poses (``ViewRenderer``).

Settings: single (target + 3 distractors), clutter (target + 6 distractors, mutual occlusion),
photo (target + 3 distractors + a photo display of the target standing next to it,
``PHOTO_NEAR_TARGET``, so that the first view sees both), heights (the table top at
0.30 / 0.60 / 0.75 m by seed, the paper's height-shift settings).

Per trial: position error |p - p_true| (p_true: the target's bounding-box centre), success
(found, error < ``--success-radius`` and the nearest object centre to p is the target), false
detection (found, but the nearest object is not the target, e.g. the photo accepted), photo
rejected (photo setting: a candidate with status "rejected: planar" lies on the display, inside
its bounds + ``PHOTO_MARGIN``, and the display was not chosen; ``photo_rejected_5cm``: the older
rule, within 5 cm of the display's centre); photo seen (the fit holds >= ``PHOTO_SEEN_MIN``
Gaussians on the display: a display outside or hidden in every view cannot fool the
localization, and the table also reports the rejection rate over the trials that saw it).

  MUJOCO_GL=egl PYTHONPATH=. python studies/grounding.py --scenes 3 --width 64 --height 48   # CPU check
  PYTHONPATH=. python studies/grounding.py --scenes 50 --width 640 --height 480 --json out.json   # GPU
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from bench._common import machine, machine_line, table, write_json  # noqa: E402
from jaxemg import config as C  # noqa: E402
from jaxemg import views as V  # noqa: E402
from jaxemg.features.oracle import OracleConfig, OracleFeatures, text_embedding  # noqa: E402
from jaxemg.grounding.active_views import camera_ik  # noqa: E402
from jaxemg.grounding.localize import REJECTED_PLANAR  # noqa: E402
from jaxemg.grounding.pipeline import PipelineConfig, ground, pipeline_for_size  # noqa: E402
from jaxemg.robot import arm_kinematics as ak  # noqa: E402
from jaxemg.sim.geometry_np import to_yaw_frame  # noqa: E402
from jaxemg.sim.object_classes import CLASS_NAMES  # noqa: E402
from jaxemg.sim import render as R  # noqa: E402
from jaxemg.sim import scenes as S  # noqa: E402
from jaxemg.splat.decoder import decode_gaussians  # noqa: E402
from jaxemg.splat.gaussians import Gaussians  # noqa: E402
from jaxemg.splat.rasterize import resolve_kernel  # noqa: E402

GAUSSIAN_FIELDS = tuple(f.name for f in dataclasses.fields(Gaussians))
STAGES = ("features_first", "plan", "capture", "features", "fit", "localize", "stance", "total")
PHOTO_NEAR_TARGET = 0.10
"""Photo setting: the gap between the display's and the target's footprints is at most this, m
(``SceneConfig.photo_near_target``). Until commit 3e29f0b the display stood anywhere along the
table's back edge, up to 0.6 m behind the target; in 3 of 50 such scenes no view saw it (the
trial then tests nothing), here every first view of seeds 0-49 holds >= 120 of its pixels at 128x96."""
SETTINGS = ("single", "clutter", "photo", "heights")
MODES = ("active", "single", "random")
HEIGHTS = (0.30, 0.60, 0.75)
BASE_HEIGHT = 0.30
"""Standing base height used for the fixed base, m (jaxemg.robot.poses' stand height is ~0.3)."""
BASE_BACK = 0.45
"""Base x behind the target, m (the arm's wrist camera reaches ~0.47 m ahead of the base)."""


PHOTO_MARGIN = 0.02
"""A rejected candidate counts as the photo display if its position lies inside the display's
bounds (object frame) grown by this, m. (Until 2026-12-18: within 5 cm of the bounds' centre,
which missed rejected pictures near the top of a 15-20 cm display in 10 of 50 scenes.)"""
PHOTO_SEEN_MIN = 20
"""A display is in the fitted field with at least this many valid Gaussians on it (fitted
displays in view carry 35-400 at 128 x 96)."""


def on_object(q, obj, margin: float):
    """Whether world points ``q`` (..., 3) lie inside ``obj``'s bounds (ObjectInfo: centre, yaw,
    object-frame half sizes) grown by ``margin``, m: a bool for one point (3,), else a (...,)
    bool array."""
    local = to_yaw_frame(np.asarray(q, np.float64) - np.asarray(obj.center, np.float64), obj.yaw)
    inside = np.all(np.abs(local) <= np.asarray(obj.half_size) + margin, axis=-1)
    return bool(inside) if inside.ndim == 0 else inside


def scene_config(setting: str, seed: int) -> S.SceneConfig:
    if setting == "single":
        return S.SceneConfig(num_distractors=3)
    if setting == "clutter":
        return S.SceneConfig(num_distractors=6, min_gap=0.01)
    if setting == "photo":
        return S.SceneConfig(num_distractors=3, photo_display=True, photo_near_target=PHOTO_NEAR_TARGET)
    if setting == "heights":
        return S.SceneConfig(num_distractors=3, support_height=HEIGHTS[seed % 3])
    raise ValueError(f"setting: expected one of {SETTINGS}, got {setting!r}")


def robot_setup(scene: S.Scene, base_back: float = BASE_BACK):
    """(base_pos, base_quat, q_first, T_first) of the fixed base and the first wrist view.

    The base stands ``base_back`` (m, default ``BASE_BACK``) behind the target along world x (facing +x, at the standing
    height; the robot has walked up to the table, its legs under the table top), and the first
    view looks at the target from the robot side: the first IK-feasible look-at pose of a
    grid (0.20-0.45 m back, 0.05-0.40 m up, the higher views first)."""
    p = np.asarray(scene.target_pos, np.float64)
    base_pos = np.array([p[0] - base_back, p[1], BASE_HEIGHT])
    base_quat = np.array([1.0, 0.0, 0.0, 0.0])
    grid = [(b, u) for u in (0.40, 0.35, 0.30, 0.25, 0.20, 0.15, 0.10, 0.05) for b in (0.30, 0.25, 0.35, 0.20, 0.40, 0.45)]
    tries = np.stack([V.look_at(p + [-b, 0.0, u], p) for b, u in grid])
    ik = camera_ik(tries, ak.ik_seeds()[0], base_pos, base_quat)
    ok = np.flatnonzero(np.asarray(ik.feasible))
    if ok.size == 0:
        raise RuntimeError(f"scene {scene.seed}: no IK-feasible first view of the target")
    i = int(ok[0])
    return base_pos, base_quat, np.asarray(ik.q[i]), np.asarray(ik.T_cw[i], np.float64)


def trial_metrics(scene: S.Scene, out, setting: str, radius: float, gaussians=None) -> dict:
    """One trial's record (module docstring). ``gaussians`` (the fit's; photo setting) adds
    ``photo_gaussians``: the valid fitted Gaussians on the display (its bounds + 5 mm), and
    ``photo_seen`` = at least ``PHOTO_SEEN_MIN`` of them (a display outside or hidden in every
    view is not in the field: nothing to reject, nothing to be fooled by)."""
    p = np.asarray(out.position_world, np.float64)
    err = float(np.linalg.norm(p - scene.target_pos))
    centres = np.stack([o.center for o in scene.objects])
    nearest = scene.objects[int(np.argmin(np.linalg.norm(centres - p, axis=1)))]
    found = out.found
    rec = {"seed": scene.seed, "target": scene.target.class_name, "status": out.status, "error_m": err if found else None,
           "success": bool(found and err < radius and nearest.is_target),
           "false_detection": bool(found and not nearest.is_target), "timings": out.timings,
           "confidence": float(out.result.confidence), "position": p.tolist(),
           "target_center": np.asarray(scene.target_pos).tolist(), "target_anchor": np.asarray(scene.target.anchor).tolist(),
           "target_half_size": np.asarray(scene.target.half_size).tolist(),
           "candidates": [{"status": int(a), "position": np.asarray(b).tolist(), "planar_reason": int(c),
                           "thickness": float(d), "flatness": float(e), "tilt": float(f), "count": int(n)}
                          for a, b, c, d, e, f, n in zip(out.candidates.status, out.candidates.position,
                                                         out.candidates.planar.reason, out.candidates.planar.thickness,
                                                         out.candidates.planar.flatness, out.candidates.planar.tilt,
                                                         out.candidates.support_count)]}
    if setting == "photo":
        photo = [o for o in scene.objects if o.class_name == "photo"][0]
        st = np.asarray(out.candidates.status)
        pos = np.asarray(out.candidates.position)
        rejected = [q for s, q in zip(st, pos) if s == REJECTED_PLANAR]
        chosen = nearest.instance_id == photo.instance_id
        rec["photo_rejected"] = bool(any(on_object(q, photo, PHOTO_MARGIN) for q in rejected) and not chosen)
        rec["photo_rejected_5cm"] = bool(any(np.linalg.norm(q - photo.center) < 0.05 for q in rejected) and not chosen)
        rec["photo_chosen"] = bool(found and chosen)
        if gaussians is not None:
            mu, valid = np.asarray(gaussians.means, np.float64), np.asarray(gaussians.valid)
            on = on_object(mu[valid], photo, 0.005)
            rec["photo_gaussians"] = int(np.sum(on))
            rec["photo_seen"] = rec["photo_gaussians"] >= PHOTO_SEEN_MIN
    return rec


def oracle_config(width: int, depicts: str | None, noise: float) -> OracleConfig:
    """The oracle as a ViT would see a 640 px wide image: patch 14 at 640 px, scaled down with
    smaller renders (a 64 px render gets 1-2 px patches; at 14 px a banana would be a fraction
    of one patch), 64 px wide maps (Feature Splatting) or the render's width if smaller."""
    return OracleConfig(patch=max(1, round(14 * width / 640)), map_width=min(64, width), photo_depicts=depicts,
                        noise=noise)


def pipeline_config(args) -> PipelineConfig:
    cfg = pipeline_for_size(args.width, args.height, args.fit_downsample, iterations=args.iterations,
                            capacity=args.capacity)
    return C.apply_overrides(cfg, args.set)


def run_trial(setting: str, seed: int, modes, args, cfg: PipelineConfig) -> list[dict]:
    scene = S.make_tabletop_scene(seed, scene_config(setting, seed))
    base_pos, base_quat, q0, T1 = robot_setup(scene, args.base_back)
    depicts = scene.target.class_name if setting == "photo" else None
    oracle = OracleFeatures(oracle_config(args.width, depicts, args.noise))
    recs = []
    with R.ViewRenderer(scene, args.width, args.height) as r:
        first = r.render(T1[None])
        for mode in modes:
            c = dataclasses.replace(cfg, view_mode=mode, seed=seed)
            t0 = time.perf_counter()
            out = ground(f"pick up the {scene.target.class_name}", first, lambda T, q: r.render(np.asarray(T, np.float64)),
                         c, feature_source=oracle, encode_text=lambda s: text_embedding(s), q_current=q0,
                         base_pos=base_pos, base_quat=base_quat, vocabulary=CLASS_NAMES[1:])
            rec = trial_metrics(scene, out, setting, args.success_radius, out.fit.gaussians)
            rec.update(setting=setting, mode=mode, wall_s=time.perf_counter() - t0, notes=out.notes,
                       num_views=int(out.views.num_views), fit_overflow=fit_occupancy(out.fit))
            if args.save_fits:
                save_fit(os.path.join(args.save_fits, f"{setting}_{seed:03d}_{mode}.npz"), out, setting, seed, mode)
            recs.append(rec)
            e = rec["error_m"]
            print(f"{setting:8s} seed {seed:3d} {mode:7s} {rec['status']:17s} err "
                  f"{'-' if e is None else f'{100 * e:.1f} cm':>8s} success {int(rec['success'])} "
                  f"false {int(rec['false_detection'])}" +
                  (f" photo rejected {int(rec['photo_rejected'])}" if setting == "photo" else "") +
                  f"  ({rec['wall_s']:.1f} s)", flush=True)
    return recs


def fit_occupancy(res) -> dict:
    """The fit's final-render capacity record (FitResult.overflow, per view): the fullest tile
    (max_per_tile_seen, the occupancy to size RasterConfig.max_per_tile from), tiles listing more
    than K (tiles_truncated), tiles that lost visible Gaussians (tiles_over_capacity: K too small
    where it matters) and Gaussians past M; plus the capacities used and ``ok``."""
    o = res.overflow
    r = res.config.raster
    return {"ok": bool(o["ok"]), "max_per_tile_seen": o["max_per_tile_seen"],
            "tiles_over_capacity": o["tiles_over_capacity"], "tiles_truncated": o.get("tiles_truncated"),
            "gaussians_over_tile_capacity": o["gaussians_over_tile_capacity"],
            "training_max_tiles_over": o.get("training_max_tiles_over"), "kernel": resolve_kernel(r, np.float32),
            "max_per_tile": r.max_per_tile, "max_tiles_per_gaussian": r.max_tiles_per_gaussian, "tile_size": r.tile_size}


def occupancy_line(recs: list[dict]) -> str:
    """One line: trials whose final render dropped visible Gaussians, and the fullest tile's
    distribution over trials (max over each trial's views)."""
    rr = [r["fit_overflow"] for r in recs if r.get("fit_overflow")]
    if not rr:
        return "tile occupancy: not recorded"
    full = np.array([max(o["max_per_tile_seen"]) for o in rr])
    bad = sum(not o["ok"] for o in rr)
    trunc = sum(bool(o["tiles_truncated"]) and max(o["tiles_truncated"]) > 0 for o in rr)
    return (f"tile overflow: {bad} of {len(rr)} trials dropped visible Gaussians; {trunc} listed more than K "
            f"(K = {rr[0]['max_per_tile']}, {rr[0]['tile_size']} px tiles, kernel {rr[0]['kernel']}); fullest tile per "
            f"trial: median {np.median(full):.0f}, p90 {np.percentile(full, 90):.0f}, max {full.max()}")


def save_fit(path: str, out, setting: str, seed: int, mode: str) -> None:
    """Writes what :mod:`studies.grounding_offline` needs to localize again without refitting:
    the fitted Gaussians (fields as named), their decoded CLIP vectors ``f_clip`` (N, Dc)
    float16, the fitted views' camera centres ``cameras`` (V, 3) world m, and the trial's
    setting / seed / mode / phrase (the scene is rebuilt from setting and seed; ``scene``: the
    repr of its SceneConfig, which the relocalization checks)."""
    g = out.fit.gaussians
    f_clip, _ = decode_gaussians(out.fit.decoder, g)
    cams = V.invert_rigid(np.asarray(out.views.T_cw, np.float64))[:, :3, 3]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **{f"g_{k}": np.asarray(getattr(g, k)) for k in GAUSSIAN_FIELDS},
                        f_clip=np.asarray(f_clip, np.float16), cameras=cams.astype(np.float32),
                        setting=setting, seed=seed, mode=mode, phrase=out.phrase,
                        scene=repr(scene_config(setting, seed)))
    os.replace(tmp, path)


def summarize(recs: list[dict]) -> list[dict]:
    rows = []
    keys = sorted({(r["setting"], r["mode"]) for r in recs}, key=lambda k: (SETTINGS.index(k[0]), MODES.index(k[1])))
    for s, m in keys:
        rr = [r for r in recs if r["setting"] == s and r["mode"] == m]
        errs = [r["error_m"] for r in rr if r["error_m"] is not None]
        stages = {}
        for r in rr:
            for k, v in r["timings"].items():
                stages.setdefault(k, []).append(v)
        row = {"setting": s, "mode": m, "n": len(rr), "median_error_cm": 100 * float(np.median(errs)) if errs else None,
               "success": float(np.mean([r["success"] for r in rr])),
               "false_detection": float(np.mean([r["false_detection"] for r in rr])),
               "found": float(np.mean([r["status"] == "found" for r in rr])),
               "stages_s": {k: float(np.mean(v)) for k, v in stages.items()}}
        if s == "photo":
            row["photo_rejected"] = float(np.mean([r["photo_rejected"] for r in rr]))
            row["photo_chosen"] = float(np.mean([r.get("photo_chosen", False) for r in rr]))
            seen = [r for r in rr if r.get("photo_seen")]
            if any("photo_seen" in r for r in rr):
                row["photo_seen"] = len(seen)
                row["photo_rejected_seen"] = float(np.mean([r["photo_rejected"] for r in seen])) if seen else None
        rows.append(row)
    return rows


def summary_table(rows: list[dict], stage_names=STAGES) -> str:
    """The printed table of :func:`summarize`'s rows (stage columns: mean seconds)."""
    def photo(r):
        if "photo_rejected" not in r:
            return ""
        txt = f"{100 * r['photo_rejected']:.0f} % ({100 * r['photo_chosen']:.0f} %)"
        if r.get("photo_rejected_seen") is not None:
            txt += f"; {100 * r['photo_rejected_seen']:.0f} % of {r['photo_seen']} seen"
        return txt
    return table(["setting", "views", "n", "median error cm", "success", "false det.",
                  "photo rejected (chosen); of the trials whose fit holds the display"]
                 + [f"{k} s" for k in stage_names],
                 [[r["setting"], r["mode"], r["n"],
                   "-" if r["median_error_cm"] is None else f"{r['median_error_cm']:.2f}",
                   f"{100 * r['success']:.0f} %", f"{100 * r['false_detection']:.0f} %",
                   photo(r)]
                  + [f"{r['stages_s'][k]:.2f}" if k in r["stages_s"] else "-" for k in stage_names] for r in rows])


def plot_errors(recs: list[dict], path: str, title: str = "") -> None:
    """Box plot of the position error (cm) per setting and view mode, success rate on top."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = sorted({(r["setting"], r["mode"]) for r in recs}, key=lambda k: (SETTINGS.index(k[0]), MODES.index(k[1])))
    colors = {"active": "tab:green", "single": "tab:gray", "random": "tab:orange"}
    fig, ax = plt.subplots(figsize=(1.0 + 0.6 * len(keys), 3.6))
    for i, (s, m) in enumerate(keys):
        rr = [r for r in recs if r["setting"] == s and r["mode"] == m]
        e = [100 * r["error_m"] for r in rr if r["error_m"] is not None]
        if e:
            bp = ax.boxplot([e], positions=[i], widths=0.6, patch_artist=True, showfliers=True)
            bp["boxes"][0].set_facecolor(colors.get(m, "white"))
        ok = np.mean([r["success"] for r in rr])
        ax.text(i, 1.02, f"{100 * ok:.0f}%", transform=ax.get_xaxis_transform(), ha="center", fontsize=7)
    ax.set_xticks(range(len(keys)), [f"{s}\n{m}" for s, m in keys], fontsize=7)
    ax.axhline(2.0, color="k", lw=0.6, ls="--")
    ax.set_ylabel("position error, cm")
    ax.set_title(title or "grounding error per setting and view mode (success on top; dashed: 2 cm)", fontsize=8, pad=14)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=3, help="scenes per setting")
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--seeds", default=None, help="comma-separated scene seeds (instead of --seed0 / --scenes)")
    ap.add_argument("--settings", default=",".join(SETTINGS))
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--height", type=int, default=48)
    ap.add_argument("--iterations", type=int, default=80, help="fit iterations")
    ap.add_argument("--fit-downsample", type=int, default=1,
                    help="PipelineConfig.fit_downsample: fit at 1/N of --width x --height (capacity and "
                         "rasterizer settings follow the fitted size)")
    ap.add_argument("--capacity", type=int, default=None, help="Gaussians (default ~0.08 per pixel of 4 views)")
    ap.add_argument("--noise", type=float, default=0.0, help="oracle feature noise")
    ap.add_argument("--success-radius", type=float, default=0.05)
    ap.add_argument("--base-back", type=float, default=BASE_BACK,
                    help="base stand-off behind the target along world x, m (robot_setup)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="PipelineConfig override")
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None, help="write a box plot of the errors here (.png)")
    ap.add_argument("--jsonl", default=None, help="append each trial's records here as it finishes (partial runs keep them)")
    ap.add_argument("--save-fits", default=None, metavar="DIR",
                    help="save each trial's fit to DIR/<setting>_<seed>_<mode>.npz (studies/grounding_offline.py localizes them again)")
    args = ap.parse_args(argv)
    settings = [s for s in args.settings.split(",") if s]
    modes = [m for m in args.modes.split(",") if m]
    for s in settings:
        if s not in SETTINGS:
            ap.error(f"--settings: unknown {s!r}; known: {', '.join(SETTINGS)}")
    for m in modes:
        if m not in MODES:
            ap.error(f"--modes: unknown {m!r}; known: {', '.join(MODES)}")
    try:
        seeds = [int(x) for x in args.seeds.split(",") if x] if args.seeds else \
            list(range(args.seed0, args.seed0 + args.scenes))
    except ValueError:
        ap.error(f"--seeds: expected comma-separated integers, got {args.seeds!r}")
    if not 0.1 <= args.base_back <= 0.8:
        ap.error(f"--base-back: expected 0.1-0.8 m, got {args.base_back}")
    cfg = pipeline_config(args)
    cfg.validate()
    recs = []
    failed = []
    for s in settings:
        for seed in seeds:
            try:
                new = run_trial(s, seed, modes, args, cfg)
                recs.extend(new)
                if args.jsonl:
                    with open(args.jsonl, "a") as f:
                        for r in new:
                            f.write(json.dumps(r, default=str) + "\n")
            except RuntimeError as e:     # a scene that cannot be set up (placement, first-view IK)
                print(f"{s:8s} seed {seed:3d} skipped: {e}", flush=True)
                failed.append({"setting": s, "seed": seed, "error": str(e)})
    rows = summarize(recs)
    m = machine()
    print()
    print(machine_line(m))
    at = (f" at {args.width // cfg.fit_downsample}x{args.height // cfg.fit_downsample} (fit_downsample "
          f"{cfg.fit_downsample})" if cfg.fit_downsample > 1 else "")
    print(f"{args.width}x{args.height}, fit{at} {cfg.fit.iterations} iterations, {cfg.fit.capacity} Gaussians, "
          f"{len(seeds)} scenes per setting")
    print(summary_table(rows))
    print(occupancy_line(recs))
    if failed:
        print(f"{len(failed)} scenes skipped (setup failed): " + "; ".join(f"{f['setting']} {f['seed']}" for f in failed))
    out = {"machine": m, "args": vars(args), "config": C.to_dict(cfg), "summary": rows, "trials": recs,
           "skipped": failed}
    write_json(args.json, out)
    if args.plot and recs:
        plot_errors(recs, args.plot, f"{args.width}x{args.height}, {len(seeds)} scenes per setting, {m['device']}, "
                                     f"commit {m['commit']}")
    return out


if __name__ == "__main__":
    main()

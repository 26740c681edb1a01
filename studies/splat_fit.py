"""Semantic Gaussian fit on generated tabletop scenes: held-out PSNR, feature cosine, fit time.

For each of ``--scenes`` seeded scenes (jaxemg.sim.scenes.make_tabletop_scene(seed), target +
3-5 distractors on a table), renders ``--views`` wrist views for fitting
(``wrist_camera_poses(target, views)``: a ring at 0.45 m, 50 deg elevation, azimuths 45, 135,
225, 315 deg) and ``--heldout`` held-out views on the same ring at the azimuths between them
("between", the default: 180 and 270 deg) or 0.1 m closer ("closer"); oracle CLIP/DINO maps
(jaxemg.features.oracle); ``fit`` (jaxemg.splat.fit) on the fitting views; ``evaluate_views``
on the held-out views. Reports per scene and the mean: held-out PSNR (whole frame, and over the
pixels some fitting view saw, ``jaxemg.views.coverage``, with their fraction), held-out CLIP / DINO
cosine (decoded rendered features vs the pooled targets, pixels inside masks), training PSNR,
init held-out PSNR (the Gaussians before optimisation), fit wall time (init + optimisation
scan + final overflow render, after compile, block_until_ready), the scan alone, compile time
(the first scene; later scenes reuse the executable) and the final overflow.

Acceptance (issue 4, item 5): mean held-out PSNR >= 25 dB over >= 5 scenes, held-out CLIP
cosine >= 0.9, fitting 4 views at 640 x 480 <= 2 s on an H100 ("warm" mean: scenes after the
first, whose init includes the kNN / render jit compiles).

Views can be cached (``--cache DIR``: compact npz per scene: uint8 images, float32 depth, int16
masks, cameras; points and conf are recomputed) so a machine without MuJoCo / OpenGL (a GPU
box) can fit views rendered elsewhere; ``--render-only`` just fills the cache.

Measured (2026-12-15, shared 2-core Xeon CPU, commit 33f85fd + working tree): 96 x 72, 150
iterations, 3000 Gaussians, CLIP 512 / DINO 384 oracle maps 64 px wide: held-out PSNR 24.64 dB
("between"; per scene 22.0, 22.5, 25.7, 28.1, 24.9) / 25.78 dB ("closer"), held-out CLIP cosine
0.971 / 0.977, DINO 0.955 / 0.962, training PSNR 31.8 dB, init held-out PSNR 23.2 dB; 75-210 s
per scene (the CPU was shared), compile 5-9 s. The H100 640 x 480 run is not done yet.
With the fixed mean background (FitConfig's default since 2026-12-18; AMD EPYC 2 cores, commit
590c8e5): 25.78 dB on scenes 0-4, 24.40 dB on scenes 5-9 (``--seed0 5``), 25.09 dB over the 10
(learned background: 24.64 / 23.53); ~60 s per scene, CLIP cosine 0.96-0.97.

  PYTHONPATH=. python studies/splat_fit.py --width 96 --height 72 --scenes 5      # CPU check
  PYTHONPATH=. python studies/splat_fit.py --width 640 --height 480 --json out.json   # H100
  PYTHONPATH=. python studies/splat_fit.py --set lr_colors=0.01 --set raster.max_per_tile=768
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from bench._common import machine, machine_line, table, write_json  # noqa: E402
from bench._fit_views import default_config, scene_views  # noqa: E402
from jaxemg import config as C  # noqa: E402
from jaxemg import views as V  # noqa: E402
from jaxemg.features.oracle import OracleConfig, OracleFeatures  # noqa: E402
from jaxemg.splat.fit import fit, mean_colour  # noqa: E402
from jaxemg.splat.fit_metrics import evaluate_views  # noqa: E402
from jaxemg.splat.init import init_from_views  # noqa: E402


# ----------------------------------------------------------------------------- main


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--scenes", type=int, default=5)
    ap.add_argument("--seed0", type=int, default=0, help="first scene seed")
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--heldout", type=int, default=2)
    ap.add_argument("--heldout-mode", default="between", choices=("between", "closer"))
    ap.add_argument("--iterations", type=int, default=None,
                    help="FitConfig.iterations (default: FitConfig's 150; bench/_fit_views.LARGE_IMAGE_ITERATIONS above 320 x 240)")
    ap.add_argument("--capacity", type=int, default=None, help="Gaussians (default ~0.08 per pixel of 4 views)")
    ap.add_argument("--clip-dim", type=int, default=512)
    ap.add_argument("--dino-dim", type=int, default=384)
    ap.add_argument("--map-width", type=int, default=64, help="feature-map width (oracle)")
    ap.add_argument("--noise", type=float, default=0.0, help="oracle noise")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="FitConfig override, e.g. lr_colors=0.01 or raster.max_per_tile=768")
    ap.add_argument("--cache", default=None, help="folder of cached views (read if present, else written)")
    ap.add_argument("--render-only", action="store_true", help="fill --cache and exit")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)

    seeds = list(range(args.seed0, args.seed0 + args.scenes))
    if args.render_only:
        for s in seeds:
            scene_views(s, args.width, args.height, args.views, args.heldout, args.heldout_mode, args.cache)
        print(f"rendered {len(seeds)} scenes into {args.cache}")
        return {}

    cfg = C.apply_overrides(default_config(args.width, args.height, args.iterations, args.capacity), args.set)
    C.validate(cfg)
    oracle = OracleFeatures(OracleConfig(clip_dim=args.clip_dim, dino_dim=args.dino_dim,
                                         map_width=args.map_width, noise=args.noise))
    rows, recs = [], []
    for s in seeds:
        t0 = time.perf_counter()
        vf, vh, info = scene_views(s, args.width, args.height, args.views, args.heldout, args.heldout_mode, args.cache)
        t_views = time.perf_counter() - t0
        ff, fh = oracle.extract(vf), oracle.extract(vh)
        g0 = init_from_views(vf, cfg.capacity, dataclasses.replace(cfg.init, num_features=cfg.latent_dim))
        bg0 = mean_colour(vf.images) if isinstance(cfg.background, str) else cfg.background
        e0 = evaluate_views(g0, None, vh, None, cfg, bg0)
        res = fit(vf, cfg, ff)
        eh = evaluate_views(res.gaussians, res.decoder, vh, fh, cfg, res.background, seen=V.coverage(vh, vf))
        et = evaluate_views(res.gaussians, res.decoder, vf, ff, cfg, res.background)
        tm = res.timings
        rec = dict(info, views_s=t_views, init_psnr=e0["psnr_mean"], heldout_psnr=eh["psnr_mean"],
                   heldout_psnr_per_view=eh["psnr"], heldout_ssim=eh["ssim_mean"],
                   heldout_psnr_seen=eh["psnr_seen_mean"], heldout_seen_fraction=eh["seen_fraction_mean"],
                   heldout_clip_cos=eh["clip_cos_mean"], heldout_dino_cos=eh["dino_cos_mean"],
                   train_psnr=et["psnr_mean"], train_clip_cos=et["clip_cos_mean"],
                   fit_s=tm["init"] + tm["optimize"] + tm["final_render"], optimize_s=tm["optimize"],
                   init_s=tm["init"], compile_s=tm["compile"], num_valid=int(np.asarray(res.gaussians.num_valid)),
                   overflow_ok=bool(res.overflow["ok"]), max_per_tile_seen=max(res.overflow["max_per_tile_seen"]),
                   heldout_overflow_ok=bool(eh["overflow"]["ok"]),
                   final_loss=float(res.history["total"][-1]))
        recs.append(rec)
        rows.append([s, info["target"], info["objects"], f"{rec['init_psnr']:.2f}", f"{rec['heldout_psnr']:.2f}",
                     f"{rec['heldout_psnr_seen']:.2f} ({100 * rec['heldout_seen_fraction']:.0f} %)",
                     f"{rec['train_psnr']:.2f}", f"{rec['heldout_clip_cos']:.3f}", f"{rec['heldout_dino_cos']:.3f}",
                     f"{rec['fit_s']:.2f}", f"{rec['optimize_s']:.2f}", f"{rec['compile_s']:.1f}",
                     "ok" if rec["overflow_ok"] else f"OVER ({rec['max_per_tile_seen']})"])
        print(" | ".join(str(x) for x in rows[-1]), flush=True)

    warm = recs[1:] if len(recs) > 1 else recs
    mean = {k: float(np.mean([r[k] for r in recs])) for k in
            ("init_psnr", "heldout_psnr", "heldout_psnr_seen", "heldout_seen_fraction", "train_psnr", "heldout_clip_cos", "heldout_dino_cos", "fit_s", "optimize_s")}
    mean["fit_s_warm"] = float(np.mean([r["fit_s"] for r in warm]))
    mean["compile_s"] = float(recs[0]["compile_s"])
    rows.append(["mean", "", "", f"{mean['init_psnr']:.2f}", f"{mean['heldout_psnr']:.2f}",
                 f"{mean['heldout_psnr_seen']:.2f} ({100 * mean['heldout_seen_fraction']:.0f} %)", f"{mean['train_psnr']:.2f}",
                 f"{mean['heldout_clip_cos']:.3f}", f"{mean['heldout_dino_cos']:.3f}",
                 f"{mean['fit_s']:.2f} (warm {mean['fit_s_warm']:.2f})", f"{mean['optimize_s']:.2f}",
                 f"{mean['compile_s']:.1f}", ""])
    m = machine()
    print()
    print(machine_line(m))
    print(f"{args.width}x{args.height}, {args.views} fitting + {args.heldout} held-out views ({args.heldout_mode}), "
          f"iterations {cfg.iterations}, capacity {cfg.capacity}, mode {cfg.mode}, latent {cfg.latent_dim}, "
          f"CLIP {args.clip_dim} / DINO {args.dino_dim} at {args.map_width} px wide, noise {args.noise}")
    print(table(["scene", "target", "objects", "init PSNR", "held-out PSNR", "held-out PSNR seen (seen px)", "train PSNR", "held-out CLIP cos",
                 "held-out DINO cos", "fit s", "scan s", "compile s", "overflow"], rows))
    accept = {"heldout_psnr>=25": mean["heldout_psnr"] >= 25.0, "heldout_psnr_seen>=25": mean["heldout_psnr_seen"] >= 25.0,
              "clip_cos>=0.9": mean["heldout_clip_cos"] >= 0.9,
              "fit<=2s (640x480, H100 only)": mean["fit_s_warm"] <= 2.0}
    print("acceptance:", accept)
    out = {"machine": m, "args": vars(args), "config": C.to_dict(cfg), "scenes": recs, "mean": mean,
           "acceptance": accept}
    write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()

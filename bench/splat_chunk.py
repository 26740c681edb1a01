"""Dense vs chunked compositing (RasterConfig.slot_chunk) on small fitting views, same process.

For ``--scenes`` generated tabletop scenes (studies/splat_fit.py's 4 fitting views, rendered or
read from ``--cache``: bench/_fit_views.py, shared with the study), the Gaussians initialised from
the views (studies/splat_fit's capacity, 0.1 per pixel of the 4 views) are rendered in all 4
views at once as in the fit (jaxemg.splat.fit.render_views) with two rasterizer settings:

  dense    raster_for_size's tiles and capacities (K = 1024 since issue 29, 448 before), every
           tile in one batch, no remat (the small-image setting used up to 2026-12-18);
  chunked  jaxemg.splat.fit.raster_for_size: the same tiles and capacities, slot_chunk 64,
           batches of 32 tiles sorted by list length, remat per chunk.

Times: forward (rgb, depth, alpha, features) and forward + backward of a loss using every
channel w.r.t. all Gaussian parameters, median of ``--repeats`` (the two settings alternate),
after a warm-up; then a ``--fit-iterations`` fit of the views with each setting (optimisation
time per iteration, compile excluded). Each setting's rgb is compared with the dense reference
renderer (jaxemg.splat.reference) view by view: max abs difference and pixels off by > 1e-3.
(Batched over views, the dense setting's projection rounds differently from a single-view
call by ~1 ulp, which can swap Gaussians of near-equal depth (init from point maps makes many)
and change a pixel's colour by up to a few 1e-2; the chunked setting's lax.map over views runs
the single-view computation.) Prints a table with the ratios dense / chunked; ``--json`` writes the records.

  MUJOCO_GL=egl PYTHONPATH=. python bench/splat_chunk.py --scenes 3 --cache runs/splatcache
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

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import machine, machine_line, table  # noqa: E402
from bench._fit_views import default_config, scene_views  # noqa: E402
from jaxemg.splat.fit import fit, raster_for_size  # noqa: E402
from jaxemg.splat.multiview import batched_cameras, render_views  # noqa: E402
from jaxemg.splat.init import init_from_views  # noqa: E402
from jaxemg.splat.reference import render_reference  # noqa: E402


def dense_config(width: int, height: int):
    """The small-image setting chunking replaced: all tiles in one batch, dense, no remat."""
    c = raster_for_size(width, height)
    return dataclasses.replace(c, slot_chunk=0, tile_batch=-(-width // c.tile_size) * -(-height // c.tile_size),
                               remat=False)


def _call_ms(f, arg) -> float:
    """Wall time of one blocking call, ms."""
    t0 = time.perf_counter()
    jax.block_until_ready(f(arg))
    return 1e3 * (time.perf_counter() - t0)


def time_renders(views, fit_cfg, rasters: dict, repeats: int) -> dict:
    """{name: {fwd_ms, fwdbwd_ms, overflow}} and the max image difference between the settings."""
    g = init_from_views(views, fit_cfg.capacity, dataclasses.replace(fit_cfg.init, num_features=fit_cfg.latent_dim))
    K, T = jnp.asarray(views.K, jnp.float32), jnp.asarray(views.T_cw, jnp.float32)
    W, H = views.width, views.height
    fns, outs = {}, {}
    for name, r in rasters.items():
        def render(p, r=r):
            return render_views(g.replace(**p), K, T, W, H, r)

        def loss(p, render=render):
            o = render(p)
            return jnp.sum(o.rgb) + jnp.sum(o.depth) + jnp.sum(o.alpha) + jnp.sum(o.features)
        fns[name] = (jax.jit(render), jax.jit(jax.grad(loss)))
        outs[name] = jax.block_until_ready(fns[name][0](g.params()))
        jax.block_until_ready(fns[name][1](g.params()))  # compile + warm-up
    times = {n: {"fwd": [], "fwdbwd": []} for n in rasters}
    for _ in range(repeats):  # alternate the settings
        for n, (f, b) in fns.items():
            times[n]["fwd"].append(_call_ms(f, g.params()))
            times[n]["fwdbwd"].append(_call_ms(b, g.params()))
    rec = {n: {"fwd_ms": float(np.median(t["fwd"])), "fwdbwd_ms": float(np.median(t["fwdbwd"])),
               "max_per_tile_seen": [int(x) for x in np.asarray(outs[n].overflow.max_per_tile_seen)],
               "tiles_over_capacity": int(np.sum(outs[n].overflow.tiles_over_capacity))}
           for n, t in times.items()}
    refs = [render_reference(g, batched_cameras(K[v], T[v], W, H), rasters["dense"]) for v in range(K.shape[0])]
    for n, o in outs.items():
        d = np.stack([np.abs(np.asarray(o.rgb[v]) - np.asarray(refs[v].rgb)).max(-1) for v in range(len(refs))])
        rec[n].update(max_rgb_diff_vs_reference=float(d.max()), pixels_over_1e3=int((d > 1e-3).sum()))
    return rec


def time_fits(views, fit_cfg, rasters: dict) -> dict:
    out = {}
    for n, r in rasters.items():
        res = fit(views, dataclasses.replace(fit_cfg, raster=r))
        out[n] = {"per_iteration_s": res.timings["optimize"] / fit_cfg.iterations, "compile_s": res.timings["compile"]}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fit-iterations", type=int, default=20, help="0 skips the fits")
    ap.add_argument("--cache", default=None, help="folder of cached views (studies/splat_fit.py's --cache)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.width * args.height > 320 * 240:
        ap.error("--width x --height: chunking is the small-image setting (<= 320 x 240)")
    rasters = {"dense": dense_config(args.width, args.height), "chunked": raster_for_size(args.width, args.height)}
    fit_cfg = default_config(args.width, args.height, max(1, args.fit_iterations), None)
    recs = []
    for s in range(args.seed0, args.seed0 + args.scenes):
        views, _, info = scene_views(s, args.width, args.height, 4, 2, "between", args.cache)
        rec = {"seed": s, "target": info["target"], "renders": time_renders(views, fit_cfg, rasters, args.repeats)}
        if args.fit_iterations:
            rec["fits"] = time_fits(views, fit_cfg, rasters)
        recs.append(rec)
        print(f"scene {s}: {rec}", flush=True)
    m = machine()
    rows = []
    for r in recs:
        d, c = r["renders"]["dense"], r["renders"]["chunked"]
        row = [r["seed"], f"{max(d['max_per_tile_seen'])}", f"{d['fwd_ms']:.0f} / {c['fwd_ms']:.0f}",
               f"{d['fwd_ms'] / c['fwd_ms']:.2f}", f"{d['fwdbwd_ms']:.0f} / {c['fwdbwd_ms']:.0f}",
               f"{d['fwdbwd_ms'] / c['fwdbwd_ms']:.2f}",
               f"{d['max_rgb_diff_vs_reference']:.1e} ({d['pixels_over_1e3']}) / "
               f"{c['max_rgb_diff_vs_reference']:.1e} ({c['pixels_over_1e3']})"]
        if "fits" in r:
            fd, fc = r["fits"]["dense"]["per_iteration_s"], r["fits"]["chunked"]["per_iteration_s"]
            row += [f"{fd:.3f} / {fc:.3f}", f"{fd / fc:.2f}"]
        rows.append(row)
    print()
    print(machine_line(m))
    print(f"{args.width}x{args.height}, 4 views, {fit_cfg.capacity} Gaussians; dense: {rasters['dense']}; "
          f"chunked: {rasters['chunked']}")
    head = ["scene", "longest list", "fwd ms dense / chunked", "ratio", "fwd+bwd ms dense / chunked", "ratio",
            "rgb vs reference: max (px > 1e-3) dense / chunked"]
    if args.fit_iterations:
        head += ["fit s/iteration dense / chunked", "ratio"]
    print(table(head, rows))
    out = {"machine": m, "args": vars(args), "rasters": {k: dataclasses.asdict(v) for k, v in rasters.items()},
           "records": recs}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()

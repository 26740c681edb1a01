"""Speed of the pure-JAX tiled rasterizer (jaxemg.splat.rasterize) on gsplat's anchor workload.

Workload = the project's gsplat anchor script, gsplat_workload.py of the shared research notes
(the gsplat 1.5.3 H100 anchor of their splatting.md, "Measured anchor"; outside this repository:
its numbers are ANCHOR_H100 below and docs/benchmarks.md), generated with seeded numpy: N random
Gaussians in front of an identity camera, means x ~ U(-1, 1), y ~ U(-0.75, 0.75), z ~ U(1, 3) m,
random unit quaternions (normalised normal draws), log-uniform scales 5-30 mm, opacity
U(0.1, 0.9), channels ~ U(0, 1); 640x480, fx = fy = 500, principal point at the centre.
Channels: RGB + F feature channels (+ expected depth + alpha) in one pass; ``--features 16,0``
gives the 19-channel and the 3-channel variants (geometry identical, same capacities).

Times (median of ``--repeats`` after ``--warmup`` calls, ``block_until_ready``; compile time of the
AOT ``lower().compile()`` reported separately):
  fwd      jit(rasterize) -> RenderOutput (rgb, depth, alpha, features, overflow).
  fwd+bwd  jit(value_and_grad) of rgb.sum() + depth.sum() + alpha.sum() + features.sum()
           w.r.t. all Gaussian params (means, log_scales, quats, opacity_logits, colors,
           features) -- the same loss as gsplat's render_colors.sum() + render_alphas.sum() with
           render_mode "RGB+ED" (its last channel is the expected depth).
Capacities: unless overridden, M = max_tiles_per_gaussian and K = max_per_tile come from an exact
probe (projection + the rasterizer's own tile rectangles, per-tile counts summed on the host):
M = the largest tile count of one Gaussian, K = the fullest tile rounded up to --k-round. The
timed run's overflow record is printed next to its times (all zeros unless a capacity is set too
low by hand).

``--gsplat``: also times gsplat.rasterization on the same arrays in the same process (CUDA events,
median of 20 after 3 warm-ups, render_mode "RGB+ED", packed=False; bench/splat_gsplat.py) and
prints ours/gsplat; without torch + gsplat + CUDA it prints why it was skipped. ``--anchor`` adds
the gsplat numbers recorded on an H100 on 2026-12-14 as a labelled column (another run, another
machine: not a same-run ratio). ``--profile``: per-stage forward times (projection, binning,
sort, per-tile lists, compositing) and the backward (min of the repeats, first --features
variant per N); with ``--sweep-tile-batch 4,64,...`` also those tile_batch values.

``--kernels xla,pallas``: one row per RasterConfig.kernel (pallas: the Triton kernels of
jaxemg/splat/composite_pallas.py, GPU only; pallas_interpret runs them anywhere, slowly); rows
after the first give their largest difference to the first kernel's images and gradients
(max |a - b| / max |b| per output).

  python bench/splat.py --n 10000 --repeats 5 --profile --sweep-tile-batch 4,64   # CPU
  python bench/splat.py --n 10000,100000,300000 --kernels xla,pallas --gsplat       # GPU
  python bench/splat.py --n 10000,100000,300000 --gsplat --anchor    # GPU, ours vs gsplat
  python bench/splat.py --n 100000 --max-per-tile 1024 --tile-batch 64 --json out.json
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

if "--gsplat" in sys.argv:  # torch shares the GPU: JAX must not grab 75 % of its memory up front
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import machine, table  # noqa: E402
from jaxemg.splat.camera import intrinsics, make_camera  # noqa: E402
from jaxemg.splat.gaussians import Gaussians, make_gaussians  # noqa: E402
from jaxemg.splat.projection import project  # noqa: E402
from jaxemg.splat.binning import tile_ids, tile_lists, tile_rects  # noqa: E402
from jaxemg.splat.composite import channel_values  # noqa: E402
from jaxemg.splat.rasterize import RasterConfig, rasterize  # noqa: E402

# gsplat 1.5.3 on an H100, 640x480, this workload (splatting.md "Measured anchor", 2026-12-14):
# (N, rendered colour channels) -> (forward ms, forward + backward ms).
ANCHOR_H100 = {(10_000, 3): (0.41, 1.65), (10_000, 19): (0.64, 1.96),
               (100_000, 3): (0.52, 1.92), (100_000, 19): (0.83, 3.99),
               (300_000, 3): (0.63, 1.84), (300_000, 19): (1.00, 4.53)}


# ------------------------------------------------------------------------------------------------
# workload
def workload(n: int, channels: int, seed: int = 0) -> dict:
    """gsplat_workload.py's distributions, float32 numpy. Geometry depends on (n, seed) only;
    colours (n, channels) come from a separate stream, so channel variants share the geometry."""
    rng = np.random.default_rng(seed)
    means = np.stack([rng.uniform(-1, 1, n), rng.uniform(-0.75, 0.75, n), rng.uniform(1, 3, n)], -1)
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    scales = np.exp(rng.uniform(np.log(0.005), np.log(0.03), (n, 3)))
    opac = rng.uniform(0.1, 0.9, n)
    colors = np.random.default_rng([seed, 1]).uniform(0, 1, (n, channels))
    f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
    return {"means": f32(means), "quats": f32(quats), "scales": f32(scales),
            "opacities": f32(opac), "colors": f32(colors)}


def to_gaussians(w: dict) -> Gaussians:
    c = w["colors"]
    o = w["opacities"].astype(np.float64)
    return make_gaussians(means=w["means"], log_scales=np.log(w["scales"]), quats=w["quats"],
                          opacity_logits=np.log(o / (1 - o)), colors=c[:, :3], features=c[:, 3:])


def identity_camera(width: int, height: int, fx: float, fy: float):
    return make_camera(intrinsics(fx, fy, width / 2, height / 2), np.eye(4), width, height)


# ------------------------------------------------------------------------------------------------
# capacities
def probe(g: Gaussians, cam, cfg: RasterConfig) -> dict:
    """Exact binning statistics with the rasterizer's own projection and tile rectangles."""
    ts = cfg.tile_size
    tx, ty = -(-cam.width // ts), -(-cam.height // ts)

    @jax.jit
    def rects(g, cam):
        proj = project(g, cam, cfg.near, cfg.far, cfg.eps2d)
        return tile_rects(proj, ts, tx, ty)

    x0, x1, y0, y1 = (np.asarray(a, np.int64) for a in rects(g, cam))
    cover = (x1 - x0) * (y1 - y0)
    vis = cover > 0
    diff = np.zeros((ty + 1, tx + 1), np.int64)
    for yy, xx, s in ((y0, x0, 1), (y0, x1, -1), (y1, x0, -1), (y1, x1, 1)):
        np.add.at(diff, (yy[vis], xx[vis]), s)
    counts = diff.cumsum(0).cumsum(1)[:ty, :tx].reshape(-1)
    return {"visible": int(vis.sum()), "intersections": int(cover.sum()),
            "max_tiles_per_gaussian": int(cover.max(initial=0)),
            "mean_tiles_per_visible": float(cover[vis].mean()) if vis.any() else 0.0,
            "max_per_tile": int(counts.max(initial=0)), "mean_per_tile": float(counts.mean()),
            "p50_per_tile": float(np.percentile(counts, 50)), "n_tiles": int(tx * ty)}


def round_up(x: int, r: int) -> int:
    return max(r, -(-x // r) * r)


def choose_config(pr: dict, args) -> RasterConfig:
    M = args.max_tiles_per_gaussian or max(1, pr["max_tiles_per_gaussian"])
    K = args.max_per_tile or round_up(pr["max_per_tile"], args.k_round)
    chunk = args.slot_chunk
    if chunk:
        K = round_up(K, chunk)  # slot_chunk must divide K
    return RasterConfig(max_tiles_per_gaussian=M, max_per_tile=K, tile_batch=args.tile_batch,
                        remat=not args.no_remat, slot_chunk=chunk, pallas_chunk=args.pallas_chunk)


def max_rel_diff(a, b) -> float:
    """max |a - b| / max |b| over a pytree's leaves (0 where b is all zero)."""
    worst = 0.0
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        scale = float(np.abs(y).max()) if y.size else 0.0
        if scale > 0:
            worst = max(worst, float(np.abs(x - y).max()) / scale)
    return worst


# ------------------------------------------------------------------------------------------------
# timing
def _block(x):
    return jax.block_until_ready(x)


def time_compiled(fn, args: tuple, repeats: int, warmup: int) -> tuple[float, float, list, object]:
    """(compile s, median ms, all ms, first output) of jit(fn) on args."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = _block(compiled(*args))
    for _ in range(max(0, warmup - 1)):
        _block(compiled(*args))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        _block(compiled(*args))
        ts.append(1e3 * (time.perf_counter() - t))
    return compile_s, float(np.median(ts)), ts, out


def forward_fn(cfg: RasterConfig):
    def fwd(p, valid, cam):
        return rasterize(Gaussians(valid=valid, **p), cam, cfg)
    return fwd


def loss_fn(cfg: RasterConfig):
    def loss(p, valid, cam):
        out = rasterize(Gaussians(valid=valid, **p), cam, cfg)
        return (out.rgb.sum() + out.depth.sum() + out.alpha.sum() + out.features.sum()), out.overflow
    return loss


def fwdbwd_fn(cfg: RasterConfig):
    return jax.value_and_grad(loss_fn(cfg), has_aux=True)


def ovf_dict(o) -> dict:
    return {"tiles_over_capacity": int(o.tiles_over_capacity),
            "max_per_tile_seen": int(o.max_per_tile_seen),
            "gaussians_over_tile_capacity": int(o.gaussians_over_tile_capacity)}


def ovf_str(o: dict) -> str:
    if o["tiles_over_capacity"] == 0 and o["gaussians_over_tile_capacity"] == 0:
        return "0"
    return (f"**{o['tiles_over_capacity']} tiles > K (max {o['max_per_tile_seen']}), "
            f"{o['gaussians_over_tile_capacity']} Gaussians > M**")


# ------------------------------------------------------------------------------------------------
# per-stage profile (prefixes of rasterize(); each stage's time = its prefix minus the previous;
# min of the repeats)
def stage_fns(cfg: RasterConfig, cam) -> dict:
    ts = cfg.tile_size
    M, K = cfg.max_tiles_per_gaussian, cfg.max_per_tile
    tiles_x, tiles_y = -(-cam.width // ts), -(-cam.height // ts)
    n_tiles = tiles_x * tiles_y

    def s_project(p, valid, cam):
        g = Gaussians(valid=valid, **p)
        proj = project(g, cam, cfg.near, cfg.far, cfg.eps2d)
        return g, proj, channel_values(g, proj)

    def s_bin(p, valid, cam):  # the rasterizer's own binning (rasterize.tile_ids)
        g, proj, values = s_project(p, valid, cam)
        tile_id, n_cover = tile_ids(proj, ts, tiles_x, tiles_y, M)
        return proj, values, n_cover, tile_id, jnp.where(proj.visible, proj.depths, jnp.inf)

    def s_lists(p, valid, cam):  # + the packed-key sort and per-tile lists (rasterize.tile_lists)
        proj, values, n_cover, tile_id, depth = s_bin(p, valid, cam)
        return proj, values, tile_lists(tile_id, depth, n_tiles, K)

    def s_full(p, valid, cam):
        return rasterize(Gaussians(valid=valid, **p), cam, cfg)

    def s_project_vjp(p, valid, cam):  # backward of the projection alone (all outputs summed)
        def f(p):
            _, proj, values = s_project(p, valid, cam)
            return (proj.means2d.sum() + proj.conics.sum() + proj.opacities.sum() + values.sum())
        return jax.value_and_grad(f)(p)

    return {"project": s_project, "bin": s_bin, "lists": s_lists, "fwd": s_full,
            "project_fwdbwd": s_project_vjp, "fwdbwd": fwdbwd_fn(cfg)}


def profile(g, cam, cfg, repeats: int, warmup: int, bwd: bool = True) -> dict:
    p, valid = g.params(), g.valid
    res = {}
    for name, fn in stage_fns(cfg, cam).items():
        if not bwd and name in ("project_fwdbwd", "fwdbwd"):
            continue
        c, _, ts, _ = time_compiled(fn, (p, valid, cam), repeats, warmup)
        ms = min(ts)  # min, not median: stage differences of a shared machine are noisy
        res[name] = {"ms": ms, "compile_s": c}
        print(f"  [profile] {name:15s} {ms:10.2f} ms (compile {c:.1f} s)", flush=True)
    ms = {k: v["ms"] for k, v in res.items()}
    stages = {"projection (+ channel values)": ms["project"],
              "binning keys (N x M tile ids)": ms["bin"] - ms["project"],
              "sort (packed tile/depth-rank key) + per-tile lists": ms["lists"] - ms["bin"],
              "compositing (K x 256 per tile) + stitch": ms["fwd"] - ms["lists"],
              "= forward": ms["fwd"]}
    if bwd:
        stages.update({"backward (fwd+bwd - fwd)": ms["fwdbwd"] - ms["fwd"],
                       "  of which projection backward (approx.)": ms["project_fwdbwd"] - ms["project"],
                       "= forward + backward": ms["fwdbwd"]})
    return {"prefix_ms": res, "stages_ms": stages}


# ------------------------------------------------------------------------------------------------
def _row(rec, pr, cfg, c_f, gs_ok, args, anchor_ok, n, C) -> list:
    caps = ("(lists unbounded)" if cfg.kernel != "xla" else f"K={cfg.max_per_tile} tb={cfg.tile_batch}"
            + (f" chunk={cfg.slot_chunk}" if cfg.slot_chunk else ""))
    row = [f"{n:,}", f"{C} + depth + alpha", cfg.kernel, f"M={cfg.max_tiles_per_gaussian} {caps}",
           f"{pr['intersections']:,} ({pr['max_per_tile']} max/tile)",
           f"{rec['fwd_ms']:.2f}", f"{rec['fwdbwd_ms']:.2f}" if "fwdbwd_ms" in rec else "-",
           f"{c_f:.1f} / {rec['compile_fwdbwd_s']:.1f}" if "compile_fwdbwd_s" in rec else f"{c_f:.1f}",
           ovf_str(rec["overflow"])]
    if gs_ok:
        gsr = rec["gsplat"]
        row += [f"{gsr['fwd_ms']:.2f}", f"{gsr['fwdbwd_ms']:.2f}", f"{rec['fwd_ms'] / gsr['fwd_ms']:.1f}x",
                f"{rec['fwdbwd_ms'] / gsr['fwdbwd_ms']:.1f}x" if "fwdbwd_ms" in rec else "-"]
    if args.anchor:
        a = ANCHOR_H100.get((n, C)) if anchor_ok else None
        row += [f"{a[0]:.2f} / {a[1]:.2f}" if a else "-"]
    if len([k for k in args.kernels.split(",") if k]) > 1:
        row += [f"{rec['max_rel_diff_images']:.1e} / {rec.get('max_rel_diff_grads', float('nan')):.1e}"
                if "max_rel_diff_images" in rec else "-"]
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ints = lambda s: [int(float(x)) for x in s.split(",") if x]  # noqa: E731
    p.add_argument("--n", type=ints, default=[10_000, 100_000, 300_000], help="Gaussian counts, comma-separated")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fx", type=float, default=500.0)
    p.add_argument("--fy", type=float, default=500.0)
    p.add_argument("--features", type=ints, default=[16, 0],
                   help="feature channels F per variant (rendered: RGB + F + depth + alpha); 16,0 = 19 and 3 channels")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--max-per-tile", type=int, default=None, help="K (default: probed)")
    p.add_argument("--max-tiles-per-gaussian", type=int, default=None, help="M (default: probed)")
    p.add_argument("--k-round", type=int, default=32, help="probed K is rounded up to a multiple of this")
    p.add_argument("--tile-batch", type=int, default=RasterConfig.tile_batch)
    p.add_argument("--no-remat", action="store_true", help="RasterConfig(remat=False)")
    p.add_argument("--slot-chunk", type=int, default=0,
                   help="RasterConfig.slot_chunk (0: dense compositing; > 0: chunked, K rounded up to a multiple)")
    p.add_argument("--kernels", default="xla", help="RasterConfig.kernel values, comma-separated (xla, pallas); "
                   "with both, the pallas rows also give their largest relative difference to xla's images and gradients")
    p.add_argument("--pallas-chunk", type=int, default=RasterConfig.pallas_chunk)
    p.add_argument("--no-bwd", action="store_true", help="time the forward only")
    p.add_argument("--gsplat", action="store_true", help="also time gsplat (torch, CUDA) in this process")
    p.add_argument("--anchor", action="store_true", help="add the recorded H100 gsplat anchor as a column")
    p.add_argument("--profile", action="store_true", help="per-stage forward/backward times (first variant per N)")
    p.add_argument("--sweep-tile-batch", type=ints, default=[], help="with --profile: also time these tile_batch values")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    info = machine()
    print(f"Machine: {info['device']}; CPU {info['cpu']}; jax {info['jax']}; {info['date']}; "
          f"commit {info['commit']}", flush=True)
    W, H = args.width, args.height
    cam = identity_camera(W, H, args.fx, args.fy)
    anchor_ok = (W, H, args.fx, args.fy) == (640, 480, 500.0, 500.0)

    gs_ok, gs_msg = False, "not requested (--gsplat)"
    if args.gsplat:
        from bench import splat_gsplat
        gs_ok, gs_msg = splat_gsplat.available()
        print(("gsplat: " if gs_ok else "gsplat: SKIPPED -- ") + gs_msg, flush=True)

    kernels = [k for k in args.kernels.split(",") if k]
    rows, results = [], []
    for n in args.n:
        geom = workload(n, 3 + max(args.features), args.seed)
        pr, cfg = None, None
        for F in args.features:
            C = 3 + F
            w = dict(geom, colors=geom["colors"][:, :C])
            g = to_gaussians(w)
            if pr is None:
                pr = probe(g, cam, RasterConfig())
                cfg = choose_config(pr, args)
                print(f"N={n}: probe {pr} -> M={cfg.max_tiles_per_gaussian} K={cfg.max_per_tile} "
                      f"tile_batch={cfg.tile_batch} remat={cfg.remat} slot_chunk={cfg.slot_chunk}", flush=True)
            pa = (g.params(), g.valid, cam)
            gs_rec, first = None, {}
            for kernel in kernels:
                kcfg = dataclasses.replace(cfg, kernel=kernel)
                rec = {"n": n, "channels": C, "features": F, "probe": pr, "kernel": kernel,
                       "config": {"max_tiles_per_gaussian": cfg.max_tiles_per_gaussian,
                                  "max_per_tile": cfg.max_per_tile, "tile_batch": cfg.tile_batch,
                                  "remat": cfg.remat, "slot_chunk": cfg.slot_chunk,
                                  "kernel": kernel, "pallas_chunk": cfg.pallas_chunk}}
                c_f, fwd_ms, fwd_all, out = time_compiled(forward_fn(kcfg), pa, args.repeats, args.warmup)
                rec.update(fwd_ms=fwd_ms, fwd_all_ms=fwd_all, compile_fwd_s=c_f, overflow=ovf_dict(out.overflow))
                grads = None
                if not args.no_bwd:
                    c_b, bwd_ms, bwd_all, ((_, o2), grads) = time_compiled(fwdbwd_fn(kcfg), pa, args.repeats,
                                                                           args.warmup)
                    rec.update(fwdbwd_ms=bwd_ms, fwdbwd_all_ms=bwd_all, compile_fwdbwd_s=c_b,
                               overflow_fwdbwd=ovf_dict(o2))
                images = (out.rgb, out.depth, out.alpha, out.features)
                if first:
                    rec["max_rel_diff_images"] = max_rel_diff(images, first["images"])
                    if grads is not None and first["grads"] is not None:
                        rec["max_rel_diff_grads"] = max_rel_diff(grads, first["grads"])
                else:
                    first = {"images": jax.device_get(images), "grads": jax.device_get(grads),
                             "kernel": kernel}
                del out, grads, images
                diff = (f", vs {first['kernel']}: images {rec['max_rel_diff_images']:.1e}, grads "
                        f"{rec.get('max_rel_diff_grads', float('nan')):.1e}" if "max_rel_diff_images" in rec else "")
                print(f"N={n} C={C} {kernel}: fwd {fwd_ms:.2f} ms, fwd+bwd {rec.get('fwdbwd_ms', float('nan')):.2f} ms, "
                      f"overflow {rec['overflow']}{diff}", flush=True)
                if gs_ok:
                    if gs_rec is None:
                        from bench import splat_gsplat
                        gs_rec = splat_gsplat.run(w, w["colors"], W, H, args.fx, args.fy)
                        print(f"  gsplat: {gs_rec}", flush=True)
                    rec["gsplat"] = gs_rec
                results.append(rec)
                rows.append(_row(rec, pr, kcfg, c_f, gs_ok, args, anchor_ok, n, C))
            del first
            if args.profile and F == args.features[0]:
                rec["profile"] = profile(g, cam, cfg, max(3, args.repeats // 2), args.warmup, not args.no_bwd)
                sweep = {}
                for tb in args.sweep_tile_batch:
                    c2 = RasterConfig(max_tiles_per_gaussian=cfg.max_tiles_per_gaussian,
                                      max_per_tile=cfg.max_per_tile, tile_batch=tb, remat=cfg.remat,
                                      slot_chunk=cfg.slot_chunk)
                    _, f_ms, _, _ = time_compiled(forward_fn(c2), pa, max(3, args.repeats // 2), args.warmup)
                    b_ms = float("nan")
                    if not args.no_bwd:
                        _, b_ms, _, _ = time_compiled(fwdbwd_fn(c2), pa, max(3, args.repeats // 2), args.warmup)
                    sweep[tb] = {"fwd_ms": f_ms, "fwdbwd_ms": b_ms}
                    print(f"  [sweep] tile_batch={tb}: fwd {f_ms:.2f} ms, fwd+bwd {b_ms:.2f} ms", flush=True)
                rec["tile_batch_sweep"] = sweep

    headers = ["N", "channels", "kernel", "capacities", "intersections", "fwd ms", "fwd+bwd ms",
               "compile s (fwd / fwd+bwd)", "overflow"]
    if gs_ok:
        headers += ["gsplat fwd ms", "gsplat fwd+bwd ms", "ours/gsplat fwd", "ours/gsplat fwd+bwd"]
    if len(kernels) > 1:
        headers += [f"max rel. diff to {kernels[0]}: images / grads"]
    if args.anchor:
        headers += ["recorded anchor: gsplat 1.5.3 H100 2026-12-14, fwd / fwd+bwd ms (other run)"]
    print()
    print(f"Machine: {info['device']}; CPU {info['cpu']}; jax {info['jax']}; {info['date']}; commit {info['commit']}")
    print(f"{W}x{H}, fx={args.fx:g}, fy={args.fy:g}; median of {args.repeats} after {args.warmup} warm-up(s); "
          f"gsplat: {gs_msg}")
    print(table(headers, rows))
    for rec in results:
        if "profile" in rec:
            print(f"\nPer-stage profile, N={rec['n']:,}, {rec['channels']} channels "
                  f"(M={rec['config']['max_tiles_per_gaussian']}, K={rec['config']['max_per_tile']}, "
                  f"tile_batch={rec['config']['tile_batch']}):")
            st = rec["profile"]["stages_ms"]
            tot_key = "= forward + backward" if "= forward + backward" in st else "= forward"
            print(table(["stage", "ms", f"% of {tot_key[2:]}"],
                        [[k, f"{v:.2f}", f"{100 * v / st[tot_key]:.0f}%"] for k, v in st.items()]))
            print("(stage = prefix time minus the previous prefix, min of the repeats; entries near 0 or "
                  "negative are below the timing noise)")
            if rec.get("tile_batch_sweep"):
                print(table(["tile_batch", "fwd ms", "fwd+bwd ms"],
                            [[tb, f"{v['fwd_ms']:.2f}", f"{v['fwdbwd_ms']:.2f}"]
                             for tb, v in rec["tile_batch_sweep"].items()]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": info, "args": vars(args), "gsplat": gs_msg, "results": results},
                      f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())

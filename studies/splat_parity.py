"""Numerical parity of jaxemg.splat with gsplat 1.5.3 on a GPU: images, alpha, depth, 2D means and
gradients of a fixed random loss (issue 29; not a speed benchmark: bench/splat.py times).

Scenes: bench/splat.py's seeded workload (N random Gaussians 1-3 m in front of the identity
camera, scales 5-30 mm, opacity 0.1-0.9), RGB + ``--features`` latent channels, at each
``--n``. Cameras (both ``--width`` x ``--height``):
  front  the identity pose, fx = fy = 500, principal point at the image centre (the anchor);
  oblique  a pose 0.4 m to the side and 0.2 m up looking at (0, 0, 2) m, fx = 520, fy = 480,
           principal point off-centre (333.3, 228.7) px (rotated R, non-zero t, fx != fy).
Conventions matched: wxyz quaternions, scales = exp(log-scales), opacities = sigmoid(logits)
(each side differentiates w.r.t. the same parameters: gsplat's inputs are computed from torch
leaves of our parameters), near 0.01, eps2d 0.3, 16 px tiles, render_mode "RGB+ED",
packed=False, classic rasterization. Ours runs each ``--kernels`` entry (pallas: the default on a
GPU; xla with capacities probed exactly, so nothing is truncated).

Per scene x camera x kernel it prints: 2D means of the Gaussians both sides keep, max |diff|
px; depth (camera z) max |diff| m; RGB max / mean |diff| and the PSNR of one render against the
other; expected depth, alpha and features max |diff|; and for the loss
L = sum(W_c * colours) + sum(W_d * depth) + sum(W_a * alpha) (W ~ U(-1, 1), seeded, fixed) the
gradient's relative L2 error ||g - g_gsplat|| / ||g_gsplat|| and cosine for means, log-scales,
quats, opacity logits, colours and features. jaxemg's geometry asks for HIGHEST precision
itself (issue 29); run this script on an older tree (studies/gpu_numerics.sh ``OLD=``) for the
numbers before.

  python studies/splat_parity.py --n 10000,100000 --json parity.json        # GPU + gsplat
Without torch + CUDA + gsplat it prints why and exits 0.
"""
from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # torch shares the GPU
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import machine, table, write_json  # noqa: E402
from bench.splat import probe, round_up, to_gaussians, workload  # noqa: E402
from bench.splat_gsplat import available  # noqa: E402
from jaxemg.splat.camera import make_camera  # noqa: E402
from jaxemg.views import look_at as look_at_pose  # noqa: E402
from jaxemg.splat.gaussians import Gaussians  # noqa: E402
from jaxemg.splat.projection import project  # noqa: E402
from jaxemg.splat.rasterize import RasterConfig, rasterize  # noqa: E402

PARAMS = ("means", "log_scales", "quats", "opacity_logits", "colors", "features")


def cameras(width: int, height: int) -> dict:
    """name -> (K (3, 3) float64, T_cw (4, 4) float64 OpenCV world-to-camera)."""
    front = (np.array([[500.0, 0, width / 2], [0, 500.0, height / 2], [0, 0, 1]]), np.eye(4))
    K2 = np.array([[520.0, 0, width / 2 + 13.3], [0, 480.0, height / 2 - 11.3], [0, 0, 1]])
    T2 = look_at_pose(np.array([0.4, -0.2, 0.0]), np.array([0.0, 0.0, 2.0]), up=(0.0, -1.0, 0.0))
    return {"front": front, "oblique": (K2, T2)}


def loss_weights(width: int, height: int, channels: int, seed: int = 7) -> dict:
    rng = np.random.default_rng(seed)
    u = lambda *s: rng.uniform(-1, 1, s).astype(np.float32)  # noqa: E731
    return {"colors": u(height, width, channels), "depth": u(height, width), "alpha": u(height, width)}


def ours(g: Gaussians, K, T, width, height, cfg: RasterConfig, w: dict) -> dict:
    cam = make_camera(K, T, width, height)
    wc, wd, wa = (jnp.asarray(w[k]) for k in ("colors", "depth", "alpha"))

    def loss(p):
        out = rasterize(Gaussians(valid=g.valid, **p), cam, cfg)
        cols = jnp.concatenate([out.rgb, out.features], -1)
        return jnp.sum(wc * cols) + jnp.sum(wd * out.depth) + jnp.sum(wa * out.alpha), out

    (_, out), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(g.params())
    proj = jax.jit(lambda g: project(g, cam, cfg.near, cfg.far, cfg.eps2d))(g)
    f = lambda x: np.asarray(x, np.float64)  # noqa: E731
    return {"colors": f(jnp.concatenate([out.rgb, out.features], -1)), "depth": f(out.depth),
            "alpha": f(out.alpha), "means2d": f(proj.means2d), "z": f(proj.depths),
            "kept": np.asarray(proj.radii).max(-1) > 0, "grads": {k: f(v) for k, v in grads.items()},
            "overflow": int(out.overflow.tiles_over_capacity) + int(out.overflow.gaussians_over_tile_capacity)}


def theirs(g: Gaussians, K, T, width, height, cfg: RasterConfig, w: dict) -> dict:
    import torch
    from gsplat import rasterization
    dev = "cuda"
    leaf = {k: torch.tensor(np.asarray(v), device=dev, requires_grad=True) for k, v in g.params().items()}
    cols = torch.cat([leaf["colors"], leaf["features"]], -1)
    Kt = torch.tensor(K, device=dev, dtype=torch.float32)[None]
    Tt = torch.tensor(T, device=dev, dtype=torch.float32)[None]
    out, alpha, meta = rasterization(leaf["means"], leaf["quats"], leaf["log_scales"].exp(),
                                     torch.sigmoid(leaf["opacity_logits"]), cols, Tt, Kt, width, height,
                                     near_plane=cfg.near, far_plane=cfg.far, eps2d=cfg.eps2d,
                                     tile_size=cfg.tile_size, render_mode="RGB+ED", packed=False,
                                     rasterize_mode="classic")
    wt = {k: torch.tensor(v, device=dev) for k, v in w.items()}
    C = cols.shape[-1]
    loss = ((wt["colors"] * out[0, ..., :C]).sum() + (wt["depth"] * out[0, ..., C]).sum()
            + (wt["alpha"] * alpha[0, ..., 0]).sum())
    loss.backward()
    f = lambda x: x.detach().double().cpu().numpy()  # noqa: E731
    radii = f(meta["radii"][0])
    return {"colors": f(out[0, ..., :C]), "depth": f(out[0, ..., C]), "alpha": f(alpha[0, ..., 0]),
            "means2d": f(meta["means2d"][0]), "z": f(meta["depths"][0]),
            "kept": (radii.reshape(radii.shape[0], -1).max(-1) > 0),
            "grads": {k: f(v.grad) for k, v in leaf.items()}}


def compare(a: dict, b: dict) -> dict:
    both = a["kept"] & b["kept"]
    d = lambda x, y: np.abs(x - y)  # noqa: E731
    rgb_a, rgb_b = a["colors"][..., :3], b["colors"][..., :3]
    mse = float(np.mean((rgb_a - rgb_b) ** 2))
    row = {"kept_ours": int(a["kept"].sum()), "kept_gsplat": int(b["kept"].sum()), "kept_both": int(both.sum()),
           "means2d_max_px": float(d(a["means2d"], b["means2d"])[both].max(initial=0)),
           "z_max_m": float(d(a["z"], b["z"])[both].max(initial=0)),
           "rgb_max": float(d(rgb_a, rgb_b).max()), "rgb_mean": float(d(rgb_a, rgb_b).mean()),
           "rgb_psnr_db": float(10 * np.log10(1.0 / mse)) if mse > 0 else float("inf"),
           "features_max": float(d(a["colors"][..., 3:], b["colors"][..., 3:]).max(initial=0)),
           "depth_max_m": float(d(a["depth"], b["depth"]).max()), "alpha_max": float(d(a["alpha"], b["alpha"]).max()),
           "grad_rel_l2": {}, "grad_cos": {}}
    for k in PARAMS:
        x, y = a["grads"][k].ravel(), b["grads"][k].ravel()
        ny = np.linalg.norm(y)
        row["grad_rel_l2"][k] = float(np.linalg.norm(x - y) / ny) if ny > 0 else 0.0
        row["grad_cos"][k] = float(x @ y / max(np.linalg.norm(x) * ny, 1e-30)) if ny > 0 else 1.0
    return row


def raster_config(kernel: str, g: Gaussians, cams: dict, width: int, height: int) -> RasterConfig:
    if kernel != "xla":
        return RasterConfig(kernel=kernel, max_tiles_per_gaussian=1024)
    base = RasterConfig()
    pr = [probe(g, make_camera(K, T, width, height), base) for K, T in cams.values()]
    return RasterConfig(max_tiles_per_gaussian=max(p["max_tiles_per_gaussian"] for p in pr),
                        max_per_tile=round_up(max(p["max_per_tile"] for p in pr), 64))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", default="10000,100000", help="Gaussian counts, comma-separated")
    ap.add_argument("--features", type=int, default=16, help="latent channels besides RGB")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--kernels", default="pallas,xla", help="RasterConfig.kernel values (pallas needs a GPU)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write all rows here")
    args = ap.parse_args(argv)
    ok, why = available()
    print(machine(), "|", why, flush=True)
    if not ok:
        print("gsplat parity skipped:", why)
        return 0
    cams = cameras(args.width, args.height)
    rows = []
    for n in (int(s) for s in args.n.split(",")):
        wl = workload(n, 3 + args.features, args.seed)
        g = to_gaussians(wl)
        w = loss_weights(args.width, args.height, 3 + args.features)
        for kernel in args.kernels.split(","):
            cfg = raster_config(kernel, g, cams, args.width, args.height)
            for cname, (K, T) in cams.items():
                a = ours(g, K, T, args.width, args.height, cfg, w)
                b = theirs(g, K, T, args.width, args.height, cfg, w)
                r = compare(a, b)
                r.update(n=n, camera=cname, kernel=kernel, overflow=a["overflow"])
                rows.append(r)
                print(f"N={n} {cname} {kernel}: means2d {r['means2d_max_px']:.2e} px, PSNR {r['rgb_psnr_db']:.1f} dB, "
                      f"worst grad rel {max(r['grad_rel_l2'].values()):.2e}", flush=True)
    head = ["N", "camera", "kernel", "means2d max px", "z max m", "RGB max / mean", "PSNR dB",
            "ED / alpha / feat max"] + [f"grad {k} rel / cos" for k in PARAMS]
    body = [[r["n"], r["camera"], r["kernel"], f"{r['means2d_max_px']:.1e}", f"{r['z_max_m']:.1e}",
             f"{r['rgb_max']:.1e} / {r['rgb_mean']:.1e}", f"{r['rgb_psnr_db']:.1f}",
             f"{r['depth_max_m']:.1e} / {r['alpha_max']:.1e} / {r['features_max']:.1e}"]
            + [f"{r['grad_rel_l2'][k]:.1e} / {r['grad_cos'][k]:.6f}" for k in PARAMS] for r in rows]
    print(table(head, body))
    worst = {"means2d_max_px": max(r["means2d_max_px"] for r in rows),
             "rgb_psnr_db_min": min(r["rgb_psnr_db"] for r in rows),
             "grad_rel_l2_max": max(max(r["grad_rel_l2"].values()) for r in rows)}
    print("worst:", worst, "| acceptance (issue 29): means2d <= 1e-3 px, PSNR >= 90 dB, grad rel <= 1e-3")
    if args.json:
        write_json(args.json, {"machine": machine(), "args": vars(args), "rows": rows, "worst": worst})
    return 0


if __name__ == "__main__":
    sys.exit(main())

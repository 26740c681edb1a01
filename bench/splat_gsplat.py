"""The torch side of bench/splat.py: the same workload through ``gsplat.rasterization`` on CUDA.

Mirrors gsplat_workload.py of the shared research notes (the recorded H100 anchor; not in this
repository) except that the Gaussians come from bench/splat.py's seeded numpy arrays, so both
renderers see the very same scene: render_mode "RGB+ED", packed=False, 640x480 identity camera,
colours of 3 + F channels; forward under torch.no_grad(); forward + backward of
render_colors.sum() + render_alphas.sum() with gradients for means, quats, scales, opacities and
colours; median of ``repeats`` CUDA-event timings after ``warmup`` calls.

Imported lazily by bench/splat.py (``--gsplat``); ``available()`` says why it cannot run.
"""
from __future__ import annotations

import numpy as np


def available() -> tuple[bool, str]:
    """(True, 'gsplat X, torch Y, GPU') or (False, reason)."""
    try:
        import torch
    except Exception as e:  # noqa: BLE001  (any import failure is a reason to skip)
        return False, f"torch is not importable ({type(e).__name__}: {e})"
    if not torch.cuda.is_available():
        return False, f"torch {torch.__version__} sees no CUDA device"
    try:
        import gsplat
    except Exception as e:  # noqa: BLE001
        return False, f"gsplat is not importable ({type(e).__name__}: {e})"
    return True, f"gsplat {gsplat.__version__}, torch {torch.__version__}, {torch.cuda.get_device_name()}"


def _bench(fn, repeats: int, warmup: int) -> float:
    import torch
    for _ in range(warmup):
        fn()
    torch.cuda.synchronize()
    ts = []
    for _ in range(repeats):
        s = torch.cuda.Event(enable_timing=True)
        e = torch.cuda.Event(enable_timing=True)
        s.record()
        fn()
        e.record()
        torch.cuda.synchronize()
        ts.append(s.elapsed_time(e))
    return float(np.median(ts))


def _run(arrays, colors, width, height, fx, fy, repeats, warmup) -> dict:
    import time

    import torch
    from gsplat import rasterization

    dev = "cuda"
    t = {k: torch.tensor(arrays[k], device=dev) for k in ("means", "quats", "scales", "opacities")}
    cols = torch.tensor(colors, device=dev)
    params = [t["means"], t["quats"], t["scales"], t["opacities"], cols]
    for p in params:
        p.requires_grad_(True)
    K = torch.tensor([[fx, 0.0, width / 2], [0.0, fy, height / 2], [0.0, 0.0, 1.0]],
                     device=dev, dtype=torch.float32)[None]
    view = torch.eye(4, device=dev)[None]

    def render():
        return rasterization(*params, view, K, width, height, render_mode="RGB+ED", packed=False)

    def fwd():
        with torch.no_grad():
            out, _, _ = render()
        return out

    def fwdbwd():
        out, alpha, _ = render()
        (out.sum() + alpha.sum()).backward()

    t0 = time.perf_counter()
    fwd()
    torch.cuda.synchronize()
    first = time.perf_counter() - t0
    return {"fwd_ms": _bench(fwd, repeats, warmup), "fwdbwd_ms": _bench(fwdbwd, repeats, warmup),
            "first_call_s": first}


def run(arrays: dict, colors: np.ndarray, width: int, height: int, fx: float, fy: float,
        repeats: int = 20, warmup: int = 3) -> dict:
    """Times gsplat on the scene (see _run) and hands the cached GPU memory back afterwards.

    Args:
      arrays: bench/splat.py workload dict (means (N,3), quats (N,4) wxyz unit, scales (N,3) m,
        opacities (N,)), float32 numpy.
      colors: (N, C) float32, all rendered channels (RGB then features).
    Returns:
      dict(fwd_ms, fwdbwd_ms, first_call_s) -- first_call_s includes gsplat's CUDA JIT build
      the first time the extension is loaded in a process.
    """
    import torch
    try:
        return _run(arrays, colors, width, height, fx, fy, repeats, warmup)
    finally:
        torch.cuda.empty_cache()

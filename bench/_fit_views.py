"""Shared by studies/splat_fit.py (fit quality) and bench/splat_chunk.py (compositing speed):
the fitting views of a generated tabletop scene (rendered, or read from a ``--cache`` folder) and
the FitConfig both scripts fit them with, so the speed benchmark times the very fit the study
scores. Not a script (underscore, like bench/_common.py); studies/ import it, bench/ imports
nothing from studies/.
"""
from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from jaxemg import views as V
from jaxemg.splat.fit import FitConfig, raster_for_size


LARGE_IMAGE_ITERATIONS = 100
"""Iterations above 320 x 240 unless --iterations is given: at 640 x 480 on an H100, 100 steps
fit 4 views in 1.70 s (held-out PSNR 26.99 dB, CLIP cos 0.943) and FitConfig's 150 in 2.39 s
(27.26 dB, 0.944) (docs/history/results_notebook.md, "640 x 480 on an H100 with the Pallas
compositor"); the issue's goal is <= 2 s."""


def default_config(width: int, height: int, iterations: int | None, capacity: int | None) -> FitConfig:
    """The FitConfig of both scripts: FitConfig defaults, with capacity 0.1 Gaussians per pixel of the 4
    views (at most 50k, FitConfig's default), :func:`jaxemg.splat.fit.raster_for_size`'s rasterizer
    settings, and LARGE_IMAGE_ITERATIONS above 320 x 240 (FitConfig's 150 below)."""
    px = 4 * width * height
    cap = capacity or int(min(50_000, max(2_000, round(0.1 * px / 1000) * 1000)))
    cfg = FitConfig(capacity=cap, raster=raster_for_size(width, height), overflow="warn")
    if iterations is None and width * height > 320 * 240:
        iterations = LARGE_IMAGE_ITERATIONS
    if iterations:
        cfg = dataclasses.replace(cfg, iterations=iterations)
    return cfg


# ----------------------------------------------------------------------------- views


def _save(path: str, v: V.Views) -> None:
    np.savez_compressed(path, images=np.round(np.asarray(v.images) * 255).astype(np.uint8),
                        depth=np.asarray(v.depth, np.float32), masks=np.asarray(v.masks).astype(np.int16),
                        K=np.asarray(v.K), T_cw=np.asarray(v.T_cw), class_ids=np.asarray(v.class_ids),
                        class_names=np.asarray(v.class_names, dtype=np.str_))


def _load(path: str) -> V.Views:
    with np.load(path) as z:
        depth, K, T = z["depth"], z["K"], z["T_cw"]
        return V.Views(images=z["images"].astype(np.float32) / 255.0, K=K, T_cw=T, depth=depth,
                       points=V.unproject(depth, K, T),
                       conf=np.where(depth > 0, np.float32(V.SYNTHETIC_CONF), np.float32(0)).astype(np.float32),
                       masks=z["masks"].astype(np.int32), class_ids=z["class_ids"].astype(np.int32),
                       class_names=tuple(str(n) for n in z["class_names"])).validate()


def scene_views(seed: int, width: int, height: int, n_views: int, n_heldout: int, heldout: str,
                cache: str | None) -> tuple[V.Views, V.Views, dict]:
    """(fitting views, held-out views, scene info) of scene ``seed`` (rendered or cached)."""
    names = None
    if cache:
        os.makedirs(cache, exist_ok=True)
        stem = os.path.join(cache, f"scene{seed}_{width}x{height}_{n_views}_{n_heldout}_{heldout}")
        names = (stem + "_fit.npz", stem + "_heldout.npz", stem + "_info.json")
        if all(os.path.exists(n) for n in names):
            with open(names[2]) as f:
                return _load(names[0]), _load(names[1]), json.load(f)
    from jaxemg.sim import render as R
    from jaxemg.sim import scenes as S

    scene = S.make_tabletop_scene(seed, S.SceneConfig(num_distractors=3 + seed % 3))
    target = scene.target_pos
    fit_poses = R.wrist_camera_poses(target, n_views)
    slot = 360.0 / n_views
    if heldout == "between":
        ho = R.wrist_camera_poses(target, n_heldout, azimuth_deg=180.0 + slot / 2, azimuth_span_deg=n_heldout * slot)
    elif heldout == "closer":
        ho = R.wrist_camera_poses(target, n_heldout, distance=0.35, azimuth_deg=180.0 + slot / 2,
                                  azimuth_span_deg=n_heldout * slot)
    else:
        raise ValueError(f"--heldout: expected 'between' or 'closer', got {heldout!r}")
    with R.ViewRenderer(scene, width, height) as r:
        vf, vh = r.render(fit_poses), r.render(ho)
    info = {"seed": seed, "target": scene.target.class_name, "objects": len(scene.objects)}
    if names:
        _save(names[0], vf)
        _save(names[1], vh)
        with open(names[2], "w") as f:
            json.dump(info, f)
        return _load(names[0]), _load(names[1]), info
    return vf, vh, info

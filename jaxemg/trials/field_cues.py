"""Gaussian-field cues of recorded demonstrations: stage 2 trained on the cues it will see
(issue 31 item 2).

The closed-loop trials with ``cues="gaussians"`` ground the scene once at the start of a trial
(:class:`jaxemg.trials.gaussian_cues.GaussianCueSource`: the first wrist view + active views, a
semantic Gaussian fit, localization) and render the cue fields of that static field at every
wrist pose. :func:`episode_field_cues` does the same for a demo: it rebuilds the demo's scene
(task and seed from its meta), grounds it from the demo's first arm pose and renders the cues at
every recorded arm pose, for the pick object current at that step (the trials' rule,
:func:`jaxemg.sim.oracle_cues.current_pick`, from the demo's ``first_placed``). The field does
not follow the objects once they move and its r_t is the grounded position, as in the trials.

Arrays added to the episode (T steps, H x W the demo's image size), float32:
``field_heatmap``, ``field_occupancy``, ``field_alpha`` (T, H, W), ``field_pca`` (T, H, W, 3),
``field_pose`` (T, 4); the meta gains ``field_cues`` (the GaussianCueConfig, view mode, grounding
seconds and localization status). ``PolicyTrainConfig.stage2_cues="field"`` trains on them.

  python -m jaxemg.trials.field_cues DEMOS --tasks cluttered_banana_to_bowl --num 10

``--source oracle_static`` writes the same arrays from the ground truth in the field's format
(:mod:`jaxemg.trials.static_cues`: no fit, a render per step), for training on every demo;
``--workers N`` runs the files in N processes.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import os
import pathlib
import sys

import mujoco
import numpy as np

from jaxemg import config as C
from jaxemg.parallel import cpu_pool
from jaxemg.policy.dataset import CUE_FIELDS, FIELD_ARRAYS
from jaxemg.sim import oracle_cues as SC
from jaxemg.sim import task_scene as TS
from jaxemg.trials.gaussian_cues import VIEW_MODES, GaussianCueConfig, GaussianCueSource
from jaxemg.trials.static_cues import StaticOracleCueSource

SOURCES = ("gaussians", "oracle_static")
"""What :func:`episode_field_cues` renders the field arrays from."""


def episode_field_cues(ep: dict, config: GaussianCueConfig = GaussianCueConfig(),
                       view_mode: str = "active", source: str = "gaussians") -> tuple[dict[str, np.ndarray], dict]:
    """(arrays ``field_<name>`` (module docstring), info) of episode ``ep`` (a
    :func:`jaxemg.sim.demos.load_episode` dict: meta task / seed / image_size, qpos (T, 6) rad,
    first_placed). ``source``: "gaussians" (a fitted field, ``config`` and ``view_mode``) or
    "oracle_static" (the ground truth in the field's format,
    :class:`jaxemg.trials.static_cues.StaticOracleCueSource`). ``info``: source, view_mode, the
    config, ground_s, status per pick object."""
    if source not in SOURCES:
        raise ValueError(f"source: expected one of {SOURCES}, got {source!r}")
    meta = ep["meta"]
    scene = TS.build_task_scene(meta["task"], int(meta["seed"]))
    d = mujoco.MjData(scene.model)
    scene.reset(d)
    q = np.asarray(ep["qpos"], np.float64)
    if q.ndim != 2 or q.shape[1] != 6:
        raise ValueError(f"qpos: expected (T, 6) arm joints, got {q.shape}")
    H, W = (int(x) for x in meta["image_size"])
    if source == "oracle_static":
        src = StaticOracleCueSource(scene, d, q[0], (H, W))
    else:
        src = GaussianCueSource(scene, d, q[0], (H, W), view_mode, config)
    fp = [int(x) for x in np.asarray(ep.get("first_placed", []))]
    out = {k: [] for k in CUE_FIELDS}
    for t in range(len(q)):
        cues = src.render(q[t], SC.current_pick_at(scene, fp, t))
        for k in CUE_FIELDS:
            out[k].append(cues[k])
    src.close()
    info = {"source": source, "view_mode": view_mode, "config": C.to_dict(config), "ground_s": float(src.ground_s),
            "status": {str(k): v for k, v in src.status.items()}}
    return {a: np.stack(out[k]).astype(np.float32) for k, a in zip(CUE_FIELDS, FIELD_ARRAYS)}, info


def add_field_cues(path: str | os.PathLike, config: GaussianCueConfig = GaussianCueConfig(),
                   view_mode: str = "active", force: bool = False, source: str = "gaussians") -> dict:
    """Adds the field cues (of ``source``, :func:`episode_field_cues`) to the episode file
    ``path`` (rewritten atomically, every other array kept); returns its ``field_cues`` meta. A
    file that already has them with the same source, config and view mode is left as is unless
    ``force``."""
    from jaxemg.sim import demos as DM

    path = pathlib.Path(path)
    want = {"source": source, "view_mode": view_mode, "config": C.to_dict(config)}
    with np.load(path, allow_pickle=False) as z:          # the meta alone first: a done file is not read whole
        old = json.loads(str(z["meta"])).get("field_cues") if "meta" in z.files else None
        done = "field_heatmap" in z.files
    if old and not force and done and all(old.get(k, "gaussians" if k == "source" else None) == v
                                          for k, v in want.items()):
        return old
    ep = DM.load_episode(path)
    arrays, info = episode_field_cues(ep, config, view_mode, source)
    meta = {**ep["meta"], "field_cues": info}
    with np.load(path, allow_pickle=False) as z:
        keep = {k: z[k] for k in z.files if k != "meta" and not k.startswith("field_")}
    # the temporary name does not end in .npz, so demo loaders globbing *.npz meanwhile (a stage 1
    # training beside this) never see a half-written file
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **keep, **arrays, meta=np.asarray(json.dumps(meta)))
    os.replace(tmp, path)
    return info


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("demos", help="demo root (DIR/<task>/*.npz)")
    p.add_argument("--tasks", default="", help="comma list (default: every task directory)")
    p.add_argument("--num", type=int, default=0, help="first N episodes per task (0: all)")
    p.add_argument("--view-mode", default="active", choices=VIEW_MODES)
    p.add_argument("--fit-size", default="", help="HxW of the grounding views (GaussianCueConfig.fit_size)")
    p.add_argument("--iterations", type=int, default=0, help="fit iterations (0: GaussianCueConfig's)")
    p.add_argument("--force", action="store_true", help="recompute files that already have field cues")
    p.add_argument("--source", default="gaussians", choices=SOURCES,
                   help="a fitted Gaussian field, or the ground truth in the field's format (oracle_static)")
    p.add_argument("--workers", type=int, default=1, help="processes (spawned, JAX on the CPU; same files as 1)")
    args = p.parse_args(argv)
    cfg = GaussianCueConfig()
    if args.fit_size:
        try:
            h, w = (int(x) for x in args.fit_size.lower().split("x"))
        except ValueError:
            p.error(f"--fit-size: expected HxW, got {args.fit_size!r}")
        cfg = dataclasses.replace(cfg, fit_size=(h, w))
    if args.iterations:
        cfg = dataclasses.replace(cfg, iterations=args.iterations)
    cfg.validate()
    root = pathlib.Path(args.demos)
    if not root.is_dir():
        p.error(f"{root} is not a directory")
    tasks = [t for t in args.tasks.split(",") if t] or sorted(q.name for q in root.iterdir() if q.is_dir())
    files = []
    for t in tasks:
        fs = sorted((root / t).glob("*.npz"))
        if not fs:
            p.error(f"no demos of task {t!r} under {root / t}")
        files += fs[:args.num] if args.num else fs
    if args.workers < 1:
        p.error(f"--workers must be >= 1, got {args.workers}")
    job = functools.partial(add_field_cues, config=cfg, view_mode=args.view_mode, force=args.force,
                            source=args.source)
    with contextlib.ExitStack() as stack:
        ex = stack.enter_context(cpu_pool(args.workers)) if args.workers > 1 else None
        for i, (f, info) in enumerate(zip(files, ex.map(job, files) if ex else map(job, files))):
            print(f"[{i + 1}/{len(files)}] {f}: {info['ground_s']:.1f} s, {info['status']}", file=sys.stderr,
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

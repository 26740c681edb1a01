"""Localize again on fits saved by ``studies/grounding.py --save-fits DIR``, with other settings.

The fit dominates a grounding trial (~20-40 s on 2 CPU cores at 128 x 96); the localization
takes well under a second. This script loads every ``DIR/*.npz`` (Gaussians, decoded CLIP
vectors, camera centres, setting, seed, mode), rebuilds the scene from setting and seed, runs
:func:`jaxemg.grounding.localize.localize_candidates` with the ``--set`` overrides of the
pipeline's ``grounding`` config and scores it as ``studies/grounding.py`` does (same metrics,
same table, with the localization's wall time). The views stay those of the saved run: only overrides that do not change the
view plan are exact (the plan reads tau, delta, relevance_mode, outlier_radius and
cluster_radius; the script says so when one of those is overridden).

  PYTHONPATH=. python studies/grounding_offline.py --fits runs/fits --set grounding.cluster_link=0.03
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
import types

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import machine, machine_line  # noqa: E402
from studies.grounding import GAUSSIAN_FIELDS, scene_config, summarize, summary_table, trial_metrics  # noqa: E402
from jaxemg import config as C  # noqa: E402
from jaxemg.features.oracle import text_embedding  # noqa: E402
from jaxemg.grounding.localize import STATUS_NAMES, localize_candidates  # noqa: E402
from jaxemg.grounding.pipeline import PipelineConfig  # noqa: E402
from jaxemg.sim import scenes as S  # noqa: E402
from jaxemg.splat.gaussians import Gaussians  # noqa: E402

PLAN_KEYS = ("tau", "delta", "relevance_mode", "outlier_radius", "cluster_radius")
"""GroundingConfig fields that the view plan reads too (overriding them offline is approximate)."""


def load_fit(path: str) -> dict:
    """The arrays and trial keys of one saved fit (``studies.grounding.save_fit``)."""
    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    for k in ("setting", "mode", "phrase", "scene"):  # "scene": fits saved since 128de68
        if k in d:
            d[k] = str(d[k])
    d["seed"] = int(d["seed"])
    d["gaussians"] = Gaussians(**{k: jnp.asarray(d.pop(f"g_{k}")) for k in GAUSSIAN_FIELDS})
    return d


def relocalize(d: dict, cfg: PipelineConfig, radius: float = 0.05) -> dict:
    """One saved fit localized with ``cfg.grounding`` and scored like a bench trial (its
    ``timings["localize"]``: wall seconds of the jitted localization, compiles included when
    the shape or config is new)."""
    sc = scene_config(d["setting"], d["seed"])
    # fits saved before 128de68 carry no "scene"; of the settings, only the photo one changed since
    saved = d.get("scene", "photo display on the back edge, before 128de68" if d["setting"] == "photo" else repr(sc))
    if saved != repr(sc):
        raise ValueError(f"{d['setting']} seed {d['seed']}: the fit was saved for another scene ({saved}) than "
                         f"scene_config now builds ({sc!r}); its ground truth would not match")
    gc = cfg.grounding
    e_pos = jnp.asarray(text_embedding(d["phrase"]), jnp.float32)
    e_neg = jnp.stack([jnp.asarray(text_embedding(n), jnp.float32) for n in gc.negatives])
    f_clip, cams = jnp.asarray(d["f_clip"], jnp.float32), jnp.asarray(d["cameras"])
    t0 = time.perf_counter()
    chosen, cands = jax.block_until_ready(localize_candidates(d["gaussians"], f_clip, e_pos, e_neg, gc, cams))
    dt = time.perf_counter() - t0
    status = STATUS_NAMES[int(chosen.status)]
    out = types.SimpleNamespace(position_world=np.asarray(chosen.position), found=status == STATUS_NAMES[0],
                                status=status, timings={"localize": dt}, result=chosen, candidates=cands)
    scene = S.make_tabletop_scene(d["seed"], sc)
    rec = trial_metrics(scene, out, d["setting"], radius, d["gaussians"])
    rec.update(setting=d["setting"], mode=d["mode"])
    return rec


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fits", required=True, help="folder of .npz fits from studies/grounding.py --save-fits")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="PipelineConfig override")
    ap.add_argument("--success-radius", type=float, default=0.05)
    ap.add_argument("--jsonl", default=None, help="write the records here")
    ap.add_argument("--quiet", action="store_true", help="only the table")
    args = ap.parse_args(argv)
    paths = sorted(glob.glob(os.path.join(args.fits, "*.npz")))
    if not paths:
        ap.error(f"--fits: no .npz files in {args.fits!r}")
    cfg = C.apply_overrides(PipelineConfig(), args.set).validate()
    approx = [k for k in args.set if k.split("=", 1)[0] in {f"grounding.{p}" for p in PLAN_KEYS}]
    if approx:
        print(f"note: {', '.join(approx)} also change the view plan; the saved views are kept (approximate)")
    relocalize(load_fit(paths[0]), cfg, args.success_radius)     # compile, so that the timings are steady
    recs = []
    for p in paths:
        rec = relocalize(load_fit(p), cfg, args.success_radius)
        recs.append(rec)
        if not args.quiet:
            e = rec["error_m"]
            print(f"{rec['setting']:8s} seed {rec['seed']:3d} {rec['mode']:7s} {rec['target']:10s} {rec['status']:17s} "
                  f"err {'-' if e is None else f'{100 * e:.1f} cm':>8s} success {int(rec['success'])}", flush=True)
    print(summary_table(summarize(recs), stage_names=("localize",)))
    print(f"{machine_line(machine())}; localize s: mean over the fits after one compile call")
    if args.jsonl:
        with open(args.jsonl, "w") as f:
            for r in recs:
                f.write(json.dumps(r, default=str) + "\n")
    return recs


if __name__ == "__main__":
    main()

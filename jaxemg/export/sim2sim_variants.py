"""Sim-to-sim on the held-out robot variants: the exported policy and the rule switch in plain C
MuJoCo on each variant of :mod:`jaxemg.posture.robot_variants`, paired on the same episodes.

  python -m jaxemg.export.sim2sim_variants EXPORT_DIR --robot-variants all|NAME,...
        [--episodes N] [--seed S] [--runtime onnx|numpy] [--out DIR]

The protocol is :mod:`jaxemg.export.sim2sim`'s (nominal randomization: no DR, pushes, noise or
latency; numpy-seeded episodes, the same for every method and variant) with the export's
model.xml edited by the variant. This is the cross-engine check of a policy trained in MJX (the
GPU config) or in C MuJoCo's batch backend, run by the deployment runtime on robots it was not
trained on. Writes OUT/sim2sim_variants.json and .md (OUT defaults to EXPORT_DIR) and prints
the table; exit status 0 done, 2 bad export directory, variant name or arguments.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Callable

from jaxemg.export import sim2sim as S
from jaxemg.posture import robot_variants as RV
from jaxemg.posture.variant_table import markdown, variant_rows
from jaxemg.stats import jsonable

METHODS = ("policy", "rule_switch")


def run_variants(export_dir: str, names: str, episodes: int | None = None, seed: int | None = None,
                 runtime: str = "onnx", log: Callable[[str], None] = print) -> dict:
    """{"variants": {name: {"edits", "results": {method: sim2sim results}}}, "rows", "markdown", ...}.
    Raises ValueError for an unknown variant name (before anything runs), Sim2SimError for a bad export."""
    variants = RV.resolve(names)
    per, rows, protocol = {}, [], None
    for i, v in enumerate(variants):
        log(f"[{i + 1}/{len(variants)}] robot variant {v.name}: {v.edits() or 'as built'}")
        results = {}
        for method in METHODS:
            blob = S.run(export_dir, episodes, seed, runtime, method, log=log,
                         edit_model=lambda m, v=v: RV.apply(v, m), robot=v.name)
            results[method], protocol = blob["results"], blob["protocol"]
        settings = list(results["policy"])
        per[v.name] = {"edits": v.edits(),
                       "results": results}
        rows += variant_rows(v.name, results, settings, METHODS)
    header = (f"# Sim-to-sim on robot variants: {export_dir}\n\nPlain C MuJoCo (the export's model.xml edited "
              f"by each variant), runtime {runtime}, {protocol['episodes']} episodes per cell, seed "
              f"{protocol['seed']}, the same numpy-seeded episodes for every method and variant; no domain "
              f"randomization, pushes, noise or latency. Variants: jaxemg/posture/robot_variants.py.")
    md = markdown(rows, header)
    return {"export_dir": os.path.abspath(export_dir), "runtime": runtime, "protocol": protocol,
            "variants": per, "rows": rows, "markdown": md}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(prog="python -m jaxemg.export.sim2sim_variants", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("export_dir", help="directory written by python -m jaxemg.export")
    ap.add_argument("--robot-variants", required=True, metavar="all|NAME,...", help="variants to run")
    ap.add_argument("--episodes", type=int, default=None, help="episodes per setting (default: the manifest's)")
    ap.add_argument("--seed", type=int, default=None, help="seed of the episodes (default: the manifest's)")
    ap.add_argument("--runtime", choices=("onnx", "numpy"), default="onnx", help="policy runtime (default onnx)")
    ap.add_argument("--out", default=None, metavar="DIR", help="output directory (default EXPORT_DIR)")
    args = ap.parse_args(argv)
    try:
        blob = run_variants(args.export_dir, args.robot_variants, args.episodes, args.seed, args.runtime)
    except (S.Sim2SimError, ValueError, ImportError) as e:
        print(f"python -m jaxemg.export.sim2sim_variants: {e}", file=sys.stderr)
        return 2
    out = args.out or args.export_dir
    os.makedirs(out, exist_ok=True)
    blob["command"] = ["python", "-m", "jaxemg.export.sim2sim_variants", *argv]
    md = blob.pop("markdown")
    with open(os.path.join(out, "sim2sim_variants.json"), "w") as f:
        json.dump(jsonable(blob), f, indent=1, allow_nan=False)
    with open(os.path.join(out, "sim2sim_variants.md"), "w") as f:
        f.write(md)
    print(md)
    print(f"wrote {os.path.join(out, 'sim2sim_variants.json')}, sim2sim_variants.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())

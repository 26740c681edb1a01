"""A posture run on the held-out robot variants (issue 33 item 1): ``evaluate.py RUN
--robot-variants all|NAME,...``.

Each variant (:mod:`jaxemg.posture.robot_variants`) edits the run's evaluation model and gets
its own env (the run's env config, ``--set`` overrides and domain randomization included, except
the ranges of what the variant edits, which it fixes: ``robot_variants.fixed_randomization``);
every method runs the protocol of
:mod:`jaxemg.posture.evaluation` on the same episodes (same seed) on every variant. Per
variant and setting: the policy's and the rule switch's success with Wilson intervals, falls,
and the paired comparison of the two on shared episodes (policy-only / rule-only successes,
exact McNemar p). Writes OUT/variants.json and OUT/variants.md (OUT defaults to
RUN_DIR/eval_variants).
"""
from __future__ import annotations

import dataclasses
import json
import os
from typing import Callable, Sequence

from jaxemg.posture import robot_variants as RV
from jaxemg.posture.eval_report import config_summary
from jaxemg.posture.evaluation import EvalConfig, evaluate
from jaxemg.posture.policy_loading import load_run
from jaxemg.posture.variant_table import markdown, variant_rows
from jaxemg.stats import jsonable


def evaluate_variants(run_dir: str, names: str, ecfg: EvalConfig, checkpoint: int | None = None,
                      out_dir: str | None = None, overrides: Sequence[str] = (), command: Sequence[str] = (),
                      log: Callable[[str], None] = print) -> dict:
    """Evaluates the run on the variants ``names`` (:func:`jaxemg.posture.robot_variants.resolve`)
    and writes OUT/variants.json, variants.md; returns the JSON content (``markdown`` added).
    Raises ValueError for an unknown variant (before anything runs), RunError for a bad run."""
    from jaxemg.posture.env import PostureEnv

    variants = RV.resolve(names)
    ecfg.validate()
    saved, cfg, env, policy, step, meta = load_run(run_dir, checkpoint, overrides)
    rows, per_variant = [], {}
    for i, v in enumerate(variants):
        log(f"[{i + 1}/{len(variants)}] robot variant {v.name}: {v.edits() or 'as built'}")
        vcfg = dataclasses.replace(cfg.env, randomization=RV.fixed_randomization(v, cfg.env.randomization, env.mj_model))
        venv = PostureEnv(vcfg, mj_model=RV.apply(v, env.mj_model))
        results, _ = evaluate(venv, policy, ecfg)
        per_variant[v.name] = {"edits": v.edits(),
                               "beyond_training": RV.beyond_training(v, env.mj_model, cfg.env.randomization),
                               "results": results}
        rows += variant_rows(v.name, results, [s.name for s in ecfg.settings], ecfg.methods)
    out_dir = out_dir or os.path.join(run_dir, "eval_variants")
    os.makedirs(out_dir, exist_ok=True)
    header = (f"# Posture run {run_dir} (checkpoint {step}) on robot variants\n\n{ecfg.episodes} episodes per "
              f"cell, evaluation seed {ecfg.seed}, the same episodes for every method and variant; domain "
              f"randomization {'on (but for the ranges of what a variant edits, fixed on it)' if cfg.env.randomization.enabled else 'off'}; backend "
              f"{cfg.env.physics.backend}. Variants: jaxemg/posture/robot_variants.py.")
    md = markdown(rows, header)
    blob = {"command": list(command), "run_dir": os.path.abspath(run_dir), "checkpoint": step,
            "overrides": list(overrides), "config": config_summary(cfg),
            "protocol": {"episodes": ecfg.episodes, "seed": ecfg.seed, "window_s": ecfg.window,
                         "initial_mode": ecfg.initial_mode, "intervals": "95% Wilson score",
                         "paired": "exact McNemar (sign test on discordant episodes)"},
            "variants": per_variant, "rows": rows}
    with open(os.path.join(out_dir, "variants.json"), "w") as f:
        json.dump(jsonable(blob), f, indent=1, allow_nan=False)
    with open(os.path.join(out_dir, "variants.md"), "w") as f:
        f.write(md)
    return {**blob, "markdown": md, "out_dir": out_dir}

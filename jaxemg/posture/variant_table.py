"""The robot-variant table (numpy only, no JAX): rows of per-variant, per-setting results of the
policy and the rule switch, their paired comparison and the markdown table. Shared by
``evaluate.py --robot-variants`` (:mod:`jaxemg.posture.variant_eval`, the training engine) and
``python -m jaxemg.export.sim2sim_variants`` (the exported policy in plain C MuJoCo).

Results have the layout of :func:`jaxemg.posture.evaluation.summarize`:
``{method: {setting: {"success": rate, "fall": rate, "per_episode": {"success": [0/1, ...]}, ...}}}``.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from jaxemg.stats import format_rate, sign_test


def paired(results: dict, setting: str, a: str = "policy", b: str = "rule_switch") -> dict:
    """{a_only, b_only, p} of methods ``a`` and ``b`` on the shared episodes of ``setting``."""
    x = np.asarray(results[a][setting]["per_episode"]["success"], bool)
    y = np.asarray(results[b][setting]["per_episode"]["success"], bool)
    w, lose = int((x & ~y).sum()), int((~x & y).sum())
    return {f"{a}_only": w, f"{b}_only": lose, "p": sign_test(w, lose)}


def variant_rows(name: str, results: dict, settings: Sequence[str], methods: Sequence[str]) -> list[dict]:
    """One row per setting of a variant's results (the JSON's ``rows``)."""
    rows = []
    for s in settings:
        r = {"variant": name, "setting": s}
        for m in methods:
            r[m] = {"success": results[m][s]["success"], "fall": results[m][s]["fall"],
                    "switch_first_right": results[m][s].get("switch_first_right")}
        if "policy" in methods and "rule_switch" in methods:
            r["policy_vs_rule"] = paired(results, s)
        rows.append(r)
    return rows


def _first(r: dict | None) -> str:
    return "n/a" if not r else format_rate(r)


def markdown(rows: list[dict], header: str) -> str:
    """The variants table (success % [95 % Wilson], falls, paired policy vs rule, the policy's
    first switch command after the shift on the rule's side)."""
    lines = [header, "",
             "| variant | setting | policy | rule switch | policy falls | policy-only / rule-only (McNemar p) "
             "| policy switch right at the first step after the shift |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        pr = r.get("policy_vs_rule")
        lines.append(f"| {r['variant']} | {r['setting']} cm | {format_rate(r['policy']['success'])} | "
                     f"{format_rate(r['rule_switch']['success'])} | {r['policy']['fall']['k']}/{r['policy']['fall']['n']} | "
                     + (f"{pr['policy_only']} / {pr['rule_switch_only']} ({pr['p']:.3g})" if pr else "") + " | "
                     + _first(r["policy"].get("switch_first_right")) + " |")
    return "\n".join(lines) + "\n"

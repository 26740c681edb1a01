"""The paper's system tables (jaxemg.system.tables, table_command, tables_config): which methods
each table runs and where, the failure stage of a trial and its counts, the parts checked before
any trial runs, the paper-style markdown and plot from trials (a fake trial runner here; the
real loop end to end is in test_system_loop.py)."""
import dataclasses
import json
import os

import jax
import numpy as np
import pytest

from jaxemg import config as C
from jaxemg.policy import checkpoint as PC
from jaxemg.policy import model as M
from jaxemg.policy.config import tiny_config
from jaxemg.system import tables as T
from jaxemg.system import trials as ST
from jaxemg.system.loop import FAILURE_STAGES, SystemConfig, failure_stage
from jaxemg.system.table_command import run_command
from jaxemg.system.tables_config import SystemTablesConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _trial(**kw) -> dict:
    t = {"success": False, "target_found": True, "target_error_m": 0.01, "base": "placed", "stance_error_m": 0.02,
         "fell": False, "false_grasp": False, "false_grasp_object": "", "failure": "missed grasp"}
    return {**t, **kw}


def test_the_failure_stage_is_the_first_stage_that_went_wrong():
    cfg = SystemConfig()
    assert failure_stage(_trial(success=True, target_found=False), cfg) == ""
    assert failure_stage(_trial(target_found=False), cfg) == "grounding miss"
    assert failure_stage(_trial(target_error_m=0.08, fell=True), cfg) == "grounding miss"
    assert failure_stage(_trial(target_error_m=float("nan")), cfg) == "grounding miss"
    assert failure_stage(_trial(stance_error_m=0.2, fell=True), cfg) == "stance not reached"
    assert failure_stage(_trial(base="none", stance_error_m=0.4), cfg) == "missed grasp"   # kept by design
    assert failure_stage(_trial(fell=True, false_grasp=True), cfg) == "fall"
    assert failure_stage(_trial(false_grasp=True), cfg) == "false grasp"
    assert failure_stage(_trial(failure="not placed"), cfg) == "not placed"
    assert failure_stage(_trial(target_error_m=0.08), dataclasses.replace(cfg, ground_tol=0.1)) == "missed grasp"
    with pytest.raises(ValueError, match="ground_tol"):
        SystemConfig(ground_tol=0.0).validate()


def test_each_table_runs_its_methods_at_its_settings():
    cfg = SystemTablesConfig(posture="exp", vla="runs/late", heights=(0.3, 0.6))
    cells, left = T.table_cells("height", cfg)
    assert [(c.setting, c.task, c.table_height) for c in cells] == [("0->30 cm", "banana_to_bowl", 0.3),
                                                                    ("0->60 cm", "banana_to_bowl", 0.6)]
    full, nobase, rule = cells[0].methods
    assert (full.base, full.posture_method, full.actor.run_dir) == ("policy", "policy", "runs/late")
    assert (nobase.label, nobase.base) == (T.NO_BASE, "none")
    assert (rule.base, rule.posture_method) == ("placed", "rule_switch") and not left
    cells, left = T.table_cells("photo", cfg)
    assert cells[0].task == "photo_banana_to_bowl" and [m.views for m in cells[0].methods] == ["active", "single"]
    assert left == ["photo: no 'RGB-only' row (the config names no vla_rgb run)"]
    cfg = dataclasses.replace(cfg, vla_rgb="runs/rgb", vla_all="runs/all")
    cells, left = T.table_cells("clutter", cfg)
    assert [m.label for m in cells[0].methods] == [T.FULL, T.SINGLE, T.RGB, T.ALL_BLOCK] and not left
    assert cells[0].methods[2].actor.run_dir == "runs/rgb"
    cells, _ = T.table_cells("blocks", cfg)
    assert [c.task for c in cells] == list(cfg.block_tasks) and [m.label for m in cells[0].methods] == [T.LATE_BLOCK,
                                                                                                      T.ALL_BLOCK]
    with pytest.raises(ValueError, match="table must be one of"):
        T.table_cells("long_horizon", cfg)


def test_bad_table_configs_are_one_clear_error():
    for kw, match in [({"full_base": "walk"}, "full_base"), ({"heights": (0.1,)}, "heights"),
                      ({"block_tasks": ("banana",)}, "unknown"), ({"posture_method": "rl"}, "posture_method"),
                      ({"system": SystemConfig(views="many")}, "system: views")]:
        with pytest.raises(C.ConfigError, match=match):
            SystemTablesConfig(**kw).validate()


def _fake_runner(method, task, seeds, cfg):
    """Trial dicts as the loop writes them: "full" and "late-block" succeed on even seeds, the others never;
    single view grasps the photo; the height shows in the stance error."""
    out = []
    for s in seeds:
        ok = method.label in (T.FULL, T.LATE_BLOCK) and s % 2 == 0
        photo = method.label == T.SINGLE and task == "photo_banana_to_bowl"
        t = _trial(success=ok, failure="" if ok else "missed grasp", false_grasp=photo,
                   false_grasp_object="distractor1_photo" if photo else "", base=method.base,
                   stance_error_m=0.02 + (cfg.scene.scene.table_height - 0.3) / 2)
        t.update(task=task, seed=s, method=method.label, collision=False, collision_with="", close_offset_cm=1.0,
                 success_time=5.0 + s % 3 if ok else float("nan"), act_ms=10.0, posture_ms=0.5,
                 container_error_m=0.01, drift_m=0.0, views=method.views,
                 timing={"navigate": 1.0, "ground": 2.0 + s, "stance": 0.5, "manipulate": 3.0, "total": 6.5 + s})
        t["stage"] = failure_stage(t, cfg)
        out.append(t)
    return out


@pytest.fixture()
def fake(monkeypatch):
    monkeypatch.setattr(ST, "run_system_seeds", _fake_runner)
    monkeypatch.setattr(T, "check_parts", lambda name, cfg: None)


def test_a_table_from_trials_rates_stages_markdown_and_plot(fake, tmp_path, monkeypatch):
    cfg = SystemTablesConfig(posture="exp", vla="hold", trials=4, seed0=10, heights=(0.3, 0.6))
    blob = T.run_table("height", cfg, str(tmp_path))
    assert len(blob["trials"]) == 2 * 3 * 4 and sorted(os.listdir(tmp_path)) == ["height_0.jsonl", "height_1.jsonl"]
    row = next(r for r in blob["summary"] if (r["setting"], r["method"]) == ("0->60 cm", T.FULL))
    assert row["success"]["k"] == 2 and row["n"] == 4
    # at 0.6 m the fake stance error (0.17 m) exceeds stance_tol (5 cm): placed bases failed at the stance,
    # the retained stance (base "none") is never "not reached"
    assert row["stages"] == {**dict.fromkeys(FAILURE_STAGES, 0), "stance not reached": 2}
    nb = next(r for r in blob["summary"] if (r["setting"], r["method"]) == ("0->60 cm", T.NO_BASE))
    assert nb["stages"]["missed grasp"] == 4 and nb["stages"]["stance not reached"] == 0
    low = next(r for r in blob["summary"] if (r["setting"], r["method"]) == ("0->30 cm", T.FULL))
    assert low["stages"]["missed grasp"] == 2 and low["task_time_s"][0] == pytest.approx(np.mean([5 + 10 % 3, 5 + 12 % 3]))
    md = blob["markdown"]
    head = md.split("Runtime")[0]
    assert "| full | 2/4, 50 % [15, 85] | 2/4, 50 % [15, 85] |" in head and "| w/o Base-RL | 0/4, 0 % " in head
    assert "stance not reached" in md and "posture step ms" in md
    # the profile: medians over seeds 10-13 (ground 2 + seed) and, in parentheses, the fastest trial
    assert "| 0->30 cm | full | 13.50 (12.00) | 0.50 | 10.0 | 0.50 | 18.0 (16.5) |" in md
    # a rerun reads the trials back instead of running them
    monkeypatch.setattr(ST, "run_system_seeds", lambda *a: pytest.fail("a trial ran again"))
    again = T.run_table("height", cfg, str(tmp_path))
    assert json.dumps(again["trials"]) == json.dumps(blob["trials"])
    assert os.path.getsize(T.plot_table(blob, str(tmp_path / "h.png"))) > 1000


def test_photo_and_blocks_tables_count_photo_grasps_and_pool_the_tasks(fake):
    cfg = SystemTablesConfig(posture="exp", vla="hold", vla_all="runs/all", trials=3, seed0=0)
    photo = T.run_table("photo", cfg)
    by = {r["method"]: r for r in photo["summary"]}
    assert by[T.SINGLE]["photo_false_grasp"]["k"] == 3 and by[T.FULL]["photo_false_grasp"]["k"] == 0
    assert "| single view | 0/3, 0 % [0, 56] | 3/3, 100 % [44, 100] |" in photo["markdown"] and "RGB-only" in photo["markdown"]   # left out, said so
    blocks = T.run_table("blocks", dataclasses.replace(cfg, block_tasks=("banana_to_bowl", "bottle_to_basket")))
    pooled = T.pooled(blocks["summary"], T.LATE_BLOCK)
    assert (pooled["k"], pooled["n"]) == (4, 6) and f"| {T.LATE_BLOCK} | 4/6, 67 % [30, 90] |" in blocks["markdown"]


def _vla_run(path, injected: str, stage: int = 2) -> str:
    cfg = tiny_config(injected=injected)
    shapes = M.param_shapes(cfg, stage == 2)
    params = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), shapes)
    PC.save(path, 0, cfg, stage, params, M.identity_stats(cfg), {"step": 0})
    return str(path)


@pytest.mark.slow
def test_parts_that_cannot_play_their_role_are_named_before_any_trial(export_dir, tmp_path):
    cfg = SystemTablesConfig(posture=export_dir, vla=_vla_run(tmp_path / "late", "last5"), seed0=0)
    T.check_parts("photo", cfg)
    for kw, match in [({"posture": ""}, "no posture export"), ({"posture": str(tmp_path / "none")}, "not a directory"),
                      ({"vla": ""}, "no VLA run"), ({"vla": str(tmp_path / "late" / "x")}, "not a run directory"),
                      ({"vla": _vla_run(tmp_path / "rgb", "none")}, "injection 'none'"),
                      ({"vla_all": str(tmp_path / "late")}, "vla_all row needs 'all'"),
                      ({"vla_rgb": str(tmp_path / "late")}, "vla_rgb: .* injection 'last5'")]:
        with pytest.raises(T.PartMismatch, match=match):
            T.check_parts("clutter", dataclasses.replace(cfg, **kw))
    (tmp_path / "empty").mkdir()
    with pytest.raises(T.PartMismatch, match="vla: .*no (finished )?checkpoint"):
        T.check_parts("photo", dataclasses.replace(cfg, vla=str(tmp_path / "empty")))


def test_the_command_names_bad_input_in_one_line(capsys, tmp_path):
    cpu = os.path.join(ROOT, "configs", "system_cpu.py")
    assert run_command(cpu, "height,longhorizon", [], str(tmp_path), []) == 2
    assert "--table: unknown ['longhorizon']" in capsys.readouterr().err
    assert run_command(cpu, "photo", ["trials=0"], str(tmp_path), []) == 2
    assert "trials must be >= 1" in capsys.readouterr().err
    assert run_command(cpu, "photo", ["vla=hold"], str(tmp_path), []) == 2
    assert "no posture export" in capsys.readouterr().err
    assert run_command(os.path.join(ROOT, "configs", "grounding.py"), "photo", [], str(tmp_path), []) == 2
    assert "not a SystemTablesConfig" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "config.json")           # nothing ran
    from jaxemg.system.table_command import load

    for path in ("system.py", "system_cpu.py"):
        assert isinstance(load(os.path.join(ROOT, "configs", path), []), SystemTablesConfig)
    json.dumps(C.to_dict(load(cpu, ["heights=(0.3, 0.75)"])))

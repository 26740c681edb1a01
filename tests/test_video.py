"""evaluate.py --video (jaxemg/posture/video.py): the recorder replays the evaluation's own
episodes (states equal to a plain env.step loop, records equal to evaluation.make_rollout's),
the offscreen renderer draws what it is given (target marker, platform, encoder offsets), the
video file holds the planned frames, and a bad MUJOCO_GL is a clear exit-2 error.

Tiny on purpose: C MuJoCo backend, nominal robot, a zero policy, a 0.1 s + 0.2 s episode and
small frames. Rendering tests skip (naming the reason) where no OpenGL backend can be created.
"""
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg import config as C
from jaxemg.posture import eval_report as R
from jaxemg.posture import evaluation as E
from jaxemg.posture import policy_loading as PL
from jaxemg.posture import video as V
from jaxemg.posture import video_recording as VR
from jaxemg.posture.env import PostureEnv
from jaxemg.posture.train_config import TrainConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ECFG = E.EvalConfig(episodes=2, seed=0, shift_time=0.1, window=0.2, initial_mode=0)  # stand; shift at step 5, 15 steps
METHODS = ("policy", "rule_switch")


def _zero_policy(obs):
    return jnp.zeros(13, jnp.float32)


@pytest.fixture(scope="module")
def env():
    cfg = C.apply_overrides(TrainConfig(), ["env.physics.backend=mujoco", "env.randomization.enabled=false"])
    return PostureEnv(cfg.env)


@pytest.fixture(scope="module")
def rec(env):
    return VR.record(env, _zero_policy, ECFG, episodes=1, methods=METHODS)


@pytest.fixture(scope="module")
def gl():
    try:
        V.prepare_gl()
    except V.VideoError as e:
        pytest.skip(f"no OpenGL backend for MuJoCo's renderer here: {e}")


# ---------------------------------------------------------------------------- recording
@pytest.mark.slow
def test_recorder_replays_the_evaluation_episodes(env, rec):
    shift, total = ECFG.steps(env.dt)
    assert (shift, total) == (5, 15)
    B, nq = len(METHODS) * len(ECFG.settings), env.mj_model.nq
    assert rec.qpos.shape == (B, total + 1, nq) and rec.target.shape == (B, total + 1, 3)
    assert rec.platform.shape == rec.mode.shape == rec.blend.shape == (B, total + 1)
    assert all(v.shape == (total, B) for v in rec.records.values())
    assert rec.method == ["policy"] * 3 + ["rule_switch"] * 3
    assert rec.setting == ["0->30", "0->60", "0->75"] * 2 and list(rec.episode) == [0] * B
    # The target plan: 0.05 m on the floor before the shift, then on the platform.
    z1 = np.tile([0.35, 0.65, 0.80], 2)
    np.testing.assert_allclose(rec.target[:, :shift, 2], 0.05, atol=1e-6)
    np.testing.assert_allclose(rec.target[:, shift:, 2], np.repeat(z1[:, None], total + 1 - shift, 1), atol=1e-6)
    np.testing.assert_allclose(rec.platform[:, shift:], np.repeat(z1[:, None] - 0.05, total + 1 - shift, 1), atol=1e-6)
    assert np.all(rec.platform[:, :shift] == 0)

    # The recorded episodes are the evaluation's: same states as episode_batch ...
    states, m_ids, s_ids, e_ids = E.episode_batch(env, ECFG)
    sel = np.nonzero(e_ids == 0)[0][: B]  # methods policy, rule_switch come first in METHODS
    np.testing.assert_array_equal(m_ids[sel], [0, 0, 0, 1, 1, 1])
    np.testing.assert_allclose(rec.qpos[:, 0], np.asarray(states.physics.qpos)[sel], atol=0)
    np.testing.assert_allclose(rec.target[:, 0, :2], np.asarray(states.info.target.xy)[sel], atol=0)
    # ... and the same records as the evaluation's own rollout of them.
    sub = jax.tree.map(lambda x: np.asarray(x)[sel], states)
    ref = jax.device_get(E.make_rollout(env, _zero_policy, total, ECFG)(sub, jnp.asarray(m_ids[sel])))
    for k, v in ref.items():
        np.testing.assert_allclose(rec.records[k], np.asarray(v), atol=1e-6, err_msg=k)
    out = E.episode_outcomes(ref, shift, env.dt, ECFG)
    np.testing.assert_array_equal(rec.outcomes["success"], out["success"])
    np.testing.assert_array_equal(rec.records["ok"][-1], out["success"])  # the overlay's verdict

    # Recorded qpos at step t = the state of a plain env.step loop (rule switch, 0->75).
    b = 5
    step = jax.jit(lambda s: env.step(s, E.baseline_action(env, s, E.RULE_SWITCH, s.info.mode)))
    s = jax.tree.map(lambda x: jnp.asarray(x[b]), sub)
    for t in range(total + 1):
        np.testing.assert_allclose(rec.qpos[b, t], np.asarray(env.physics.readout(s.physics).qpos),
                                   atol=1e-6, err_msg=f"step {t}")
        np.testing.assert_allclose(rec.target[b, t], np.asarray(s.info.target.position(s.info.step)), atol=1e-7)
        s = step(s)
    # The rule switch crouches for the 0.05 m target (blend moving towards crouch).
    assert rec.mode[b, 1] == 1 and rec.blend[b, shift] > 0


@pytest.mark.slow
def test_frame_plan_and_options(rec):
    plan = V.frame_plan(rec, fps=25, hold=0.1)
    assert len(plan) == rec.qpos.shape[0]
    p = plan[0]
    # t = 0, 0.04, ..., 0.28 s -> steps 0, 2, ..., 14; then the last state (15) and a 0.1 s hold.
    np.testing.assert_array_equal(p, [0, 2, 4, 6, 8, 10, 12, 14, 15, 15, 15])
    np.testing.assert_array_equal(V.frame_plan(rec, fps=50, hold=0)[0], np.arange(16))
    assert V.parse_size("320x240") == (320, 240) and V.parse_methods(" policy, rule_switch,") == METHODS
    with pytest.raises(V.VideoError, match="WIDTHxHEIGHT"):
        V.parse_size("big")
    for bad, msg in (({"path": "x.avi"}, ".mp4 or .gif"), ({"path": "/nonexistent-dir/x.mp4"}, "does not exist"),
                     ({"methods": ("policy", "dance")}, "unknown methods"), ({"width": 101}, "even"),
                     ({"episodes": 3}, "> --episodes 2")):
        cfg = V.VideoConfig(**{"path": "x.mp4", **bad})
        with pytest.raises(V.VideoError, match=msg):
            cfg.validate(eval_episodes=2)


# ---------------------------------------------------------------------------- rendering
@pytest.mark.slow
def test_renderer_draws_robot_target_and_platform(env, rec, gl):
    W, H = 160, 120
    b = 5  # rule switch, 0->75
    with V.SceneRenderer(env.mj_model, W, H, distance=1.5) as sr:
        first = sr.render(rec.qpos[b, 0], rec.target[b, 0], rec.platform[b, 0], azimuth=150.0)
        again = sr.render(rec.qpos[b, 0], rec.target[b, 0], rec.platform[b, 0], azimuth=150.0)
        last = sr.render(rec.qpos[b, -1], rec.target[b, -1], rec.platform[b, -1], azimuth=150.0)
        assert first.shape == (H, W, 3) and first.dtype == np.uint8
        assert first.std() > 10  # not a constant image
        assert np.abs(first.astype(int) - again.astype(int)).mean() < 0.05  # the same state, the same image
        assert np.abs(first.astype(int) - last.astype(int)).sum() > 0  # robot moved, target and platform appeared
        # Same robot state, target on the floor vs on the 0.75 m platform: the yellow marker moves up.
        q = rec.qpos[b, 0]
        low = sr.render(q, rec.target[b, 0], 0.0, azimuth=150.0)
        high = sr.render(q, rec.target[b, -1], 0.75, azimuth=150.0)
        rows = []
        for img in (low, high):
            r, g, bl = (img[..., i].astype(int) for i in range(3))
            yellow = (r > 150) & (g > 110) & (bl < 80) & (g - bl > 80)
            assert yellow.sum() >= 4, "target marker not visible"
            rows.append(np.nonzero(yellow)[0].mean())
        assert rows[1] < rows[0] - 5, rows  # higher target -> higher in the image (smaller row)
        # The drawn platform: same target, with and without the box under it.
        no_box = sr.render(q, rec.target[b, -1], 0.0, azimuth=150.0)
        assert np.abs(no_box.astype(int) - high.astype(int)).sum() > 0
        # Encoder offsets enter the render model's qpos0 (hinge angle = qpos - qpos0).
        calf = env.mj_model.body("FL_calf").id
        sr.render(q, rec.target[b, 0], 0.0, joint_offset=np.zeros(12))
        x0 = sr.data.xpos[calf].copy()
        shifted = sr.render(q, rec.target[b, 0], 0.0, joint_offset=np.full(12, 0.1))
        assert np.linalg.norm(sr.data.xpos[calf] - x0) > 1e-3
        assert np.abs(shifted.astype(int) - low.astype(int)).sum() > 0


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # the reader starts ffmpeg
def test_video_file_has_the_planned_frames(rec, env, gl, tmp_path):
    import imageio.v2 as iio

    for name, size in (("out.mp4", (96, 64)), ("out.gif", (64, 48))):
        cfg = V.VideoConfig(path=str(tmp_path / name), width=size[0], height=size[1], fps=25, hold=0.1,
                            shadows=False)
        cfg.validate(ECFG.episodes)
        lines = []

        class Sink:  # progress goes to a stream
            def write(self, s):
                lines.append(s)

            def flush(self):
                pass

        info = V.render_video(rec, env.mj_model, cfg, progress=V.Progress(66, stream=Sink()))
        expect = sum(len(p) for p in V.frame_plan(rec, 25, 0.1))
        assert info["frames"] == expect == 66
        assert [e["first_frame"] for e in info["episodes"]] == list(range(0, 66, 11))
        assert [e["success"] for e in info["episodes"]] == list(rec.outcomes["success"])
        assert "rendered 66/66 frames" in lines[-1]
        reader = iio.get_reader(str(tmp_path / name))
        frames = [f for f in reader]  # (list() asks the ffmpeg reader for its length: inf)
        reader.close()
        if name.endswith(".mp4"):
            assert len(frames) == expect
        else:  # Pillow merges identical consecutive GIF frames (the held last frames at least)
            assert 6 * 9 <= len(frames) < expect
        assert frames[0].shape[:2] == (size[1], size[0]), name
        assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5, name


# ---------------------------------------------------------------------------- command line
@pytest.mark.parametrize("gl_value, words", [("nonsense", "invalid MUJOCO_GL='nonsense'"),
                                             ("disable", "turns MuJoCo's rendering off")])
def test_bad_mujoco_gl_is_a_clear_error(tmp_path, gl_value, words):
    env = {**os.environ, "MUJOCO_GL": gl_value}
    r = subprocess.run([sys.executable, "evaluate.py", str(tmp_path / "run"), "--video", str(tmp_path / "v.mp4")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2, r.stderr[-2000:]
    assert words in r.stderr and "libegl1" in r.stderr and "libosmesa6" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "v.mp4").exists()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
def test_cli_video_runs_after_the_evaluation(env, rec, gl, tmp_path, monkeypatch, capsys):
    """evaluate.py's glue: the evaluation's files first, then the video; a failing video is exit 2
    with the evaluation kept. (The checkpoint and evaluation are stubbed: tests/test_evaluate.py
    covers them.)"""
    import importlib.util

    spec = importlib.util.spec_from_file_location("evaluate_cli", os.path.join(ROOT, "evaluate.py"))
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    calls = []

    def fake_eval(run_dir, ecfg, **kw):
        calls.append("evaluation")
        return {"markdown": "| table |", "out_dir": str(tmp_path), "files": {"learning_curve": None}, "checkpoint": 1}

    monkeypatch.setattr(R, "run_evaluation", fake_eval)
    monkeypatch.setattr(PL, "load_run", lambda *a, **k: (None, None, env, _zero_policy, 1, {}))

    def fake_record(env_, policy, ecfg, episodes, methods):  # test_recorder_... covers record()
        assert env_ is env and (ecfg.episodes, ecfg.window, episodes, methods) == (2, 0.2, 1, METHODS)
        return rec

    monkeypatch.setattr(VR, "record", fake_record)
    path = tmp_path / "cli.mp4"
    argv = [str(tmp_path), "--episodes", "2", "--window", "0.2", "--video", str(path), "--size", "64x48",
            "--fps", "10", "--video-methods", "policy,rule_switch"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert calls == ["evaluation"] and path.stat().st_size > 0
    # 0.3 s episodes at 10 fps: 4 frames + a 0.5 s hold = 9 per episode, 6 episodes.
    assert f"wrote {path}: 54 frames, 10 fps, 64x48" in out and "rule_switch 0->75 episode 0" in out

    def broken(*a, **k):
        calls.append("video")
        raise V.VideoError("cannot create MuJoCo's offscreen renderer with MUJOCO_GL='egl': boom")

    monkeypatch.setattr(V, "make_video", broken)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert calls == ["evaluation", "evaluation", "video"]
    assert "no video: cannot create MuJoCo's offscreen renderer" in err and "evaluation's files are written" in err

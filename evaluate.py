#!/usr/bin/env python3
"""Evaluate a posture-policy run on the paper's height shifts (0->30, 0->60, 0->75 cm).

  python evaluate.py RUN_DIR [--checkpoint STEP] [--episodes N] [--seed S] [--out DIR]
                     [--set env.key=value ...] [--window 4.0] [--initial-mode stand|crouch]
                     [--video out.mp4 [--video-episodes 1] [--video-methods policy,rule_switch]
                      [--fps 25] [--size 640x480]]

Loads RUN_DIR/config.json and the latest (or --checkpoint) checkpoint (a damaged latest one is
named in one line and the newest checkpoint that reads is used instead), runs N fixed-seed
episodes per setting for the trained policy (deterministic), the rule switch (zero residuals,
crouch iff the target is below 0.30 m above the floor) and no posture control (zero residuals,
initial mode kept: w/o Base-RL), all on the same episodes, with the run's domain randomization.
Writes OUT/eval.json, OUT/eval.md, OUT/learning_curve.png, OUT/success.png (OUT defaults to
RUN_DIR/eval) and prints the markdown tables. The protocol and the success definition are in
jaxemg/posture/evaluation.py. ``--set`` changes the evaluation env only (env.* keys), e.g.
``--set env.physics.backend=mujoco`` or ``--set env.randomization.enabled=false``.
``--video PATH`` (.mp4 or .gif) then films episodes 0..K-1 of every setting for the chosen
methods, the very episodes of the evaluation, rendered offscreen by MuJoCo into one file
(jaxemg/posture/video.py). It needs ``pip install 'jaxemg[video]'`` and an OpenGL backend
(MUJOCO_GL=egl, the default it sets: Debian/Ubuntu libegl1 + libgl1 with Mesa or the NVIDIA
driver; or MUJOCO_GL=osmesa: libosmesa6); both are checked before the evaluation starts.

``--robot-variants all|NAME,...`` evaluates instead on held-out Go2 + arm variants (joint damping,
contact softness, gains, payload, ...: jaxemg/posture/robot_variants.py), each with the same
episodes, and writes OUT/variants.json, variants.md (OUT defaults to RUN_DIR/eval_variants).

Policy runs (RUN_DIR of ``train.py --config configs/policy_cpu.py``, config.json ``kind``
"policy"): an offline metric only (closed-loop evaluation is issue 7 item 5):

  python evaluate.py RUN_DIR --demos DIR [--checkpoint STEP] [--samples N] [--seed S] [--out DIR]

the action MSE (raw units, real steps) of sampled chunks against the demo chunks of N random
steps of the held-out demos DIR/<task>/*.npz of the run's tasks (e.g. ``python -m
jaxemg.sim.demos --seed 1000 --num 2 --height 24 --width 32 --cues --out DIR``; stage 2
needs ``--cues``); writes OUT/offline.json (OUT defaults to RUN_DIR/eval).
The whole system (issue 32): the paper's tables, regenerated end to end in simulation from a
posture run (or its export) and VLA runs (jaxemg/system/tables.py; configs/system.py):

  python evaluate.py --system configs/system.py --table height|photo|clutter|blocks[,...]
                     --posture RUN_OR_EXPORT --vla VLA_RUN [--set vla_rgb=RUN --set vla_all=RUN]
                     [--set trials=50 --set workers=2 ...] [--out DIR]

writes OUT/config.json and per table OUT/<table>.json, .md, .png (OUT defaults to
runs/system_tables; trials resume from OUT/<table>_<k>.jsonl).
Exit status: 0 done, 2 bad run directory, checkpoint (none that reads, or --checkpoint damaged)
or arguments, or no video (missing OpenGL backend or writer; the evaluation's files are written
before the video is rendered).
"""
from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", nargs="?", default=None, help="run directory written by train.py")
    p.add_argument("--checkpoint", type=int, default=None, metavar="STEP", help="checkpoint step (default: latest)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per setting (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes (default 0)")
    p.add_argument("--out", default=None, metavar="DIR", help="output directory (default RUN_DIR/eval)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override an env config field for evaluation, e.g. --set env.physics.backend=mujoco")
    p.add_argument("--window", type=float, default=None, metavar="S",
                   help="evaluation window after the shift, s (default 4.0)")
    p.add_argument("--initial-mode", choices=("stand", "crouch"), default="crouch",
                   help="mode at reset (default crouch: the rule's mode for the 0-cm target)")
    p.add_argument("--video", default=None, metavar="PATH",
                   help="also film evaluation episodes into PATH (.mp4 or .gif)")
    p.add_argument("--video-episodes", type=int, default=1, metavar="K",
                   help="with --video: film episodes 0..K-1 of every setting (default 1)")
    p.add_argument("--video-methods", default="policy", metavar="M,M",
                   help="with --video: methods filmed, comma-separated (default policy; e.g. policy,rule_switch)")
    p.add_argument("--fps", type=float, default=25.0, help="with --video: frames per second (default 25)")
    p.add_argument("--size", default="640x480", metavar="WxH", help="with --video: frame size (default 640x480)")
    p.add_argument("--robot-variants", default=None, metavar="all|NAME,...",
                   help="evaluate on held-out robot variants (jaxemg/posture/robot_variants.py) instead; "
                        "writes OUT/variants.json, variants.md (OUT default RUN_DIR/eval_variants)")
    p.add_argument("--demos", default=None, metavar="DIR", help="policy runs: held-out demos for the offline metric")
    p.add_argument("--samples", type=int, default=64, help="policy runs: demo steps of the offline metric (default 64)")
    p.add_argument("--system", default=None, metavar="CONFIG", help="the whole system's tables: a configs/system*.py file")
    p.add_argument("--table", default=None, metavar="NAME[,NAME]", help="with --system: height, photo, clutter, blocks")
    p.add_argument("--posture", default=None, metavar="DIR", help="with --system: posture run or export (posture=)")
    p.add_argument("--vla", default=None, metavar="RUN", help="with --system: the full system's VLA run (vla=)")
    args = p.parse_args(argv)
    if args.system is not None:
        return _evaluate_system(args, argv)
    if args.run_dir is None:
        p.error("a RUN_DIR, or --system CONFIG --table NAME")
    from jaxemg import config as C
    from jaxemg.cli import run_kind

    try:
        kind = run_kind(args.run_dir)
    except FileNotFoundError:
        kind = "posture"  # the posture evaluation names what is missing
    except C.ConfigError as e:
        print(f"evaluate.py: {e}", file=sys.stderr)
        return 2
    return EVALUATORS[kind](args, argv)


def _evaluate_system(args, argv: list[str]) -> int:
    """The whole system's tables (jaxemg.system.table_command)."""
    import json

    from jaxemg.system.table_command import run_command

    if args.table is None:
        print("evaluate.py: --system needs --table NAME[,NAME] (height, photo, clutter, blocks)", file=sys.stderr)
        return 2
    sets = [f"{k}={json.dumps(v)}" for k, v in (("posture", args.posture), ("vla", args.vla)) if v is not None]
    return run_command(args.system, args.table, sets + list(args.overrides), args.out, ["evaluate.py", *argv])


def _evaluate_posture(args, argv: list[str]) -> int:
    """The height-shift evaluation of a posture run (eval.json, eval.md, plots, --video)."""
    video = None
    if args.video is not None:  # before anything imports mujoco: it reads MUJOCO_GL on import
        from jaxemg.posture import video as V
        try:
            V.prepare_gl()
            w, h = V.parse_size(args.size)
            video = V.VideoConfig(path=args.video, episodes=args.video_episodes,
                                  methods=V.parse_methods(args.video_methods), fps=args.fps, width=w, height=h)
            video.validate(args.episodes)
            V.check_writer(video.path)
        except V.VideoError as e:
            print(f"evaluate.py: {e}", file=sys.stderr)
            return 2

    from jaxemg.posture import eval_report as R
    from jaxemg.posture import evaluation as E
    from jaxemg.posture import policy_loading as PL

    ecfg = E.EvalConfig(episodes=args.episodes, seed=args.seed,
                        initial_mode=E.MODE_NAMES.index(args.initial_mode),
                        **({} if args.window is None else {"window": args.window}))
    if args.robot_variants is not None:
        return _evaluate_variants(args, argv, ecfg)
    try:
        blob = R.run_evaluation(args.run_dir, ecfg, checkpoint=args.checkpoint, out_dir=args.out,
                                overrides=args.overrides, command=["evaluate.py", *argv])
    except PL.RunError as e:  # also EvalError; a damaged checkpoint, or none that reads
        print(f"evaluate.py: {e}", file=sys.stderr)
        return 2
    print(blob["markdown"])
    print(f"wrote {blob['out_dir']}/eval.json, eval.md, success.png"
          + (", learning_curve.png" if blob["files"]["learning_curve"] else " (no metrics.csv: no learning curve)"))
    if video is not None:
        try:
            # the checkpoint the evaluation read (a fallback was reported once, by the evaluation)
            _, _, env, policy, _, _ = PL.load_run(args.run_dir, blob["checkpoint"], args.overrides)
            info = V.make_video(env, policy, ecfg, video)
        except (V.VideoError, PL.RunError) as e:
            print(f"evaluate.py: no video: {e} (the evaluation's files are written)", file=sys.stderr)
            return 2
        print(f"wrote {info['path']}: {info['frames']} frames, {info['fps']:g} fps, {info['width']}x{info['height']}")
        for ep in info["episodes"]:
            t = ep["first_frame"] / info["fps"]
            verdict = f"success (settled after {ep['settle_time_s']:.2f} s)" if ep["success"] else "failure"
            print(f"  {t:6.1f} s  {ep['method']} {ep['setting']} episode {ep['episode']}: {verdict}")
    return 0


def _evaluate_variants(args, argv: list[str], ecfg) -> int:
    """The posture run on held-out robot variants (jaxemg.posture.variant_eval)."""
    from jaxemg.posture import policy_loading as PL
    from jaxemg.posture import variant_eval as VE

    try:
        blob = VE.evaluate_variants(args.run_dir, args.robot_variants, ecfg, checkpoint=args.checkpoint,
                                    out_dir=args.out, overrides=args.overrides, command=["evaluate.py", *argv])
    except (ValueError, PL.RunError) as e:
        print(f"evaluate.py: {e}", file=sys.stderr)
        return 2
    print(blob["markdown"])
    print(f"wrote {blob['out_dir']}/variants.json, variants.md")
    return 0


def _evaluate_policy(args, argv: list[str]) -> int:
    """The offline action MSE of a VLA policy run on held-out demos (offline.json)."""
    import json
    import os

    if args.demos is None:
        print("evaluate.py: a policy run needs --demos DIR (held-out demos)", file=sys.stderr)
        return 2
    from jaxemg.policy import training as PT
    from jaxemg.policy.dataset import load_demos

    try:
        cfg = PT.load_run_config(args.run_dir)
        episodes = load_demos(args.demos, tuple(cfg.tasks))
        blob = PT.offline_action_mse(args.run_dir, episodes, args.samples, args.seed, args.checkpoint)
        if blob["stage"] == 2:
            blob["cue_reliance"] = PT.cue_reliance(args.run_dir, episodes, max(args.samples, 2), args.seed,
                                                   args.checkpoint)
    except (FileNotFoundError, ValueError) as e:
        print(f"evaluate.py: {e}", file=sys.stderr)
        return 2
    out = args.out or os.path.join(args.run_dir, "eval")
    os.makedirs(out, exist_ok=True)
    blob = {**blob, "demos": os.path.abspath(args.demos), "episodes": len(episodes), "seed": args.seed}
    with open(os.path.join(out, "offline.json"), "w") as f:
        json.dump(blob, f, indent=2)
    print(f"stage {blob['stage']}: action MSE {blob['action_mse']:.5f} over {blob['samples']} chunks "
          f"of {len(episodes)} held-out episodes; wrote {out}/offline.json")
    if "cue_reliance" in blob:
        r = blob["cue_reliance"]
        print(f"cue reliance: diffusion loss {r['loss_own_cues']:.5f} with each step's own cues, "
              f"{r['loss_other_cues']:.5f} with another step's (ratio {r['ratio']:.3f}; 1 = cues ignored)")
    return 0


EVALUATORS = {"posture": _evaluate_posture, "policy": _evaluate_policy}
"""How each :data:`jaxemg.cli.RUN_KINDS` kind is evaluated."""


if __name__ == "__main__":
    sys.exit(main())

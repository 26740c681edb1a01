"""python -m jaxemg.export RUN_DIR [--out DIR] [--checkpoint STEP]

Exports the posture policy of a training run for deployment: DIR/policy.onnx (raw 58-d
observation in, normalizer folded in; outputs residuals [B, 12], switch_prob [B, 1],
switch_logit [B, 1]), DIR/policy_weights.npz (the same for the numpy runtime), DIR/model.xml
(the training robot model) and DIR/deploy.json (observation layout, joint orders, poses, PD
targets, gains, timing, evaluation protocol, file hashes). DIR defaults to RUN_DIR/export.
Check it with ``python -m jaxemg.export.sim2sim DIR``. See docs/export.md.
Exit status: 0 done, 2 bad run directory, checkpoint or arguments.
"""
from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(prog="python -m jaxemg.export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", help="run directory written by train.py")
    p.add_argument("--out", default=None, metavar="DIR", help="export directory (default RUN_DIR/export)")
    p.add_argument("--checkpoint", type=int, default=None, metavar="STEP", help="checkpoint step (default: latest)")
    args = p.parse_args(argv)

    try:
        from jaxemg.export.exporter import ExportError, export_run
        from jaxemg.export.manifest import ManifestError
    except ModuleNotFoundError as e:  # onnx: part of jaxemg's install
        print(f"python -m jaxemg.export: {e}; reinstall jaxemg with its dependencies: pip install -e .",
              file=sys.stderr)
        return 2

    try:
        export_run(args.run_dir, args.out, args.checkpoint)
    except (ExportError, ManifestError) as e:
        print(f"python -m jaxemg.export: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Deployment export of the posture policy and the sim-to-sim check (docs/export.md).

- ``python -m jaxemg.export RUN_DIR --out DIR [--checkpoint STEP]``: writes DIR/policy.onnx,
  policy_weights.npz, model.xml and deploy.json (:mod:`jaxemg.export.exporter`).
- :mod:`jaxemg.export.runtime`: numpy-only policy and controller for the robot side.
- ``python -m jaxemg.export.sim2sim DIR``: runs the export in plain C MuJoCo on the
  height-shift protocol (:mod:`jaxemg.export.sim2sim`).

This package's ``__init__`` imports nothing: runtime, manifest and sim2sim stay free of JAX.
"""

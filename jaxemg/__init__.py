"""jaxemg: embodied multimodal grounding for a Go2 quadruped manipulator, in JAX.

Packages, bottom to top (each imports only those before it; docs/architecture.md, "Layers";
pyproject.toml's import-linter contract checks it):
  config, precision, rng, stats, gl, views   base modules (typed configs, matmul precision,
                                             seeding, Wilson intervals, OpenGL, calibrated views)
  robot      the Go2 + arm: parameter tables, MuJoCo model, poses, frames, kinematics, stance
  features   2D semantic features (CLIP, DINOv2, the simulation oracle)
  sim        MuJoCo scenes, the one renderer, manipulation tasks, scripted expert, demos
  splat      semantic 3D Gaussian splatting (projection, rasterizer, fit)
  grounding  open-vocabulary 3D grounding with active views and photo rejection
  rl         a generic PPO trainer and its run machinery (knows no env)
  posture    the posture env, its configs, evaluation and videos
  policy     the diffusion VLA with semantic injection: model, training, checkpoints
  trials     closed-loop trials of manipulation policies and their cue sources
  export     the posture policy for deployment (ONNX, manifest, numpy runtime, sim-to-sim)
  cli        shared command-line pieces of train.py and evaluate.py
"""

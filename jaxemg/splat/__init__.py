"""Semantic 3D Gaussian splatting in pure JAX (no heavy imports at package import).

Modules:
  gaussians.py   Gaussians pytree (means, log_scales, wxyz quats, opacity logits, colors,
                 low-dim feature latent, valid mask), covariance, validated make_gaussians.
  camera.py      Camera (K, OpenCV T_cw, static width/height), make_camera, look_at,
                 se3_exp / se3_perturb (pose gradients).
  projection.py  project(): 3D -> 2D screen-space Gaussians (gsplat v1.5.3 EWA semantics),
                 compositing constants.
  rasterize.py   rasterize(): the fast tiled renderer (RasterConfig capacities, RenderOutput,
                 Overflow report, check_overflow).
  reference.py   render_reference(): dense, plainly written renderer = the specification.
"""

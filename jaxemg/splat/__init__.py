"""Semantic 3D Gaussian splatting in pure JAX (no heavy imports at package import).

Modules:
  gaussians.py         Gaussians pytree (means, log_scales, wxyz quats, opacity logits, colors,
                       low-dim feature latent, valid mask), covariance, validated make_gaussians.
  camera.py            Camera (K, OpenCV T_cw, static width/height), make_camera, look_at (the
                       pose from jaxemg.views.look_at), se3_exp / se3_perturb (pose gradients).
  projection.py        project(): 3D -> 2D screen-space Gaussians (gsplat v1.5.3 EWA
                       semantics), compositing constants.
  The rasterizer:
  rasterize.py         rasterize(): the fast tiled renderer's entry (algorithm overview),
                       stitching, the Pallas dispatch.
  raster_config.py     RasterConfig (static capacities, kernel choice), resolve_kernel.
  binning.py           tiles covered per Gaussian, the (tile, depth) sort, per-tile lists.
  composite.py         the XLA per-tile compositor (dense or chunked slots).
  composite_pallas.py  the Pallas (Triton) per-tile compositor for GPUs.
  render_output.py     RenderOutput, Overflow report, check_overflow.
  reference.py         render_reference(): dense, plainly written renderer = the specification.
  The fit:
  fit.py               fit(): views (+ features) -> fitted Gaussians and decoder (overview).
  fit_config.py        FitConfig, raster_for_size.
  fit_loop.py          the loss and the jitted optimisation scan.
  densify.py           screen-space gradients, clone / split / prune at fixed capacity.
  feature_targets.py   CLIP / DINO targets, decoding the rendered latent.
  multiview.py         rendering V views at once (render_views, render_all, composite).
  fit_metrics.py       evaluate_views (held-out PSNR / SSIM / feature cosines), overflow reports.
  init.py              Gaussians initialised from the views' confident points (kNN scales).
  losses.py            L1, SSIM, PSNR, cosine losses.
  decoder.py           the latent -> CLIP / DINO MLP.
"""

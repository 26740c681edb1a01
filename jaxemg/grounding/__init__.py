"""Open-vocabulary 3D grounding on a Semantic-3DGS (pure JAX; no heavy imports at import).

Modules:
  config.py     GroundingConfig / PlanarConfig (tau, delta, support thresholds, robust step,
                ICP, planar check) and DEFAULT_NEGATIVES ("object", "things", "stuff", "texture").
  relevance.py  per-Gaussian relevance s_k: the paper's softmax over [positive, negatives]
                and LERF's pairwise-min variant.
  localize.py   localize(): support, weighted centroid, PCA pose, not-found / planar status,
                confidence -> GroundingResult; refine_pose() (ICP to a template); describe().
  pose.py       weighted PCA frame (deterministic sign convention), Kabsch, point-to-point ICP.
  planar.py     planar_check(): flat + display-tilted + coplanar-panel photo rejection.
  components.py spatial connected components of a support (component_keep, grow_connected).
  pipeline.py   ground(): instruction + first view -> planned views, fit, target, stance.
  cues.py       the policy's cue images rendered from the grounded Gaussians.
  The view planner (active view acquisition):
  active_views.py     plan_views(), candidate_poses() (the steps: its docstring).
  coarse_support.py   the target's rough support in the first view.
  camera_ik.py        IK of wrist-camera poses with the base fixed.
  view_visibility.py  which support points a candidate camera sees (coarse z-buffer).
  view_selection.py   the greedy choice of views (coverage, new directions, motion).
"""

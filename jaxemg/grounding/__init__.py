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
"""

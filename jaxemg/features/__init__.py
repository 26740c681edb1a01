"""Per-view 2D semantic features for semantic Gaussian splatting (no heavy imports at import).

Modules:
  types.py    FeatureMaps (CLIP map, DINO map, instance masks at a feature-map resolution) and
              the FeatureSource protocol every extractor implements (the simulation oracle here;
              real CLIP / DINOv2 / SAM extractors later).
  pooling.py  mask-aware average pooling (each mask's pixels get the mask's mean vector), the
              vectorised segment-sum version and a plain loop reference.
  oracle.py   OracleFeatures: CLIP/DINO-like maps derived from simulated segmentation, and
              text_embedding(class_name), the matching "text encoder" of the oracle.
"""

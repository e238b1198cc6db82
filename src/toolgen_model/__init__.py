"""ToolGen's learned models, ROS-free: PointNet++ operators, G_reset (a conditional flow-matching generator of
the tool's reset cloud), G_path (per-point trajectory flow + per-step SVD) and D_score (tool scorer), the learned
baselines, with their dataset, losses, training and checkpoint format.

Modules:
- `config`: `ModelConfig`, `BaselineConfig`, `TrainConfig` (validated; no torch import).
- `pointnet2`: PointNet++ in plain torch (FPS, ball query, set abstraction, feature propagation).
- `scene`: the model frame and the clouds the networks see (the paper's normalisation).
- `networks`: D_score, G_reset and G_path.
- `baselines`: BC-E2E, BC-Joint and BC-Latent.
- `procrustes`: per-point flow -> rigid motion (weighted SVD per step).
- `data`: training samples from the demonstrations, batched and augmented.
- `losses`: training losses and validation metrics.
- `training`: resumable training of ToolGen's networks or the baselines.
- `checkpoint`: the checkpoint format and its validating loader.
- `model_card`: the card shipped beside a weights file.
- `cli`: `toolgen train`.

Imports: toolgen_common only (third-party: numpy, scipy, torch, yaml, matplotlib for the curves). ROS: none.
"""

# Fine-tuning trained weights (`toolgen train --init data/weights/toolgen.pt`) with the camera-view augmentation
# (TrainConfig.one_sided_share, 0.5 by default): half the samples see the real tool only where three cameras above
# it see it, as the perception node's fused cloud of a held tool is, for D_score, G_reset (its condition, source
# and target) and G_path (its reset input). A new cosine schedule, low: the weights start trained. Fields:
# toolgen_model/config.py; anything not named keeps its default.
model:
  centre_modes: 3  # as the shipped weights
train:
  epochs: 100
  learning_rate: 0.00025
  min_learning_rate: 0.00001
  time_limit_min: 35

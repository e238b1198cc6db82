# Fine-tuning trained weights (`toolgen train --init data/weights/toolgen.pt`) with G_path's recovery augmentation
# (TrainConfig.reset_error_m / reset_error_rad / recovery_steps, on by default) and a mixture centroid for G_reset
# (its new head trained from scratch; --init keeps every other weight). A new cosine schedule, low: the weights
# start trained. Fields: toolgen_model/config.py; anything not named keeps its default. Its 2026-12-22 run on
# 200 Roll demos and 100 of each other task, from the weights shipped before, made today's data/weights/toolgen.pt
# (its model card; the run had `threads: 1` beside another run, 31.4 min).
model:
  centre_modes: 3  # a Roll sheet near the dough's centre can be reached from either side (README, "Measured here")
train:
  epochs: 40
  learning_rate: 0.00025
  min_learning_rate: 0.00001
  time_limit_min: 40

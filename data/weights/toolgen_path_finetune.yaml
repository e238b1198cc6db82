# Fine-tuning G_path alone (`toolgen train --init data/weights/toolgen.pt`) with its recovery augmentation
# (TrainConfig.reset_error_m / reset_error_rad / recovery_steps, on by default): D_score and G_reset keep the shipped
# weights bit for bit, so only what G_path does from an off reset can change. A new cosine schedule, low: the
# weights start trained. Fields: toolgen_model/config.py; anything not named keeps its default. Its 2026-12-22
# run (200 Roll, 100 of each other task) lost to the full fine-tune: Roll 0.797 against 0.858 (README).
train:
  trained_parts: [path]
  epochs: 60
  learning_rate: 0.00025
  min_learning_rate: 0.00001
  time_limit_min: 30

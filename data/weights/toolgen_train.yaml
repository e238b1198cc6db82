# Training configuration of the shipped weights (data/weights/toolgen.pt): `make train`, one stage from scratch on
# the 200-per-task demos of `make demos` (720 training demos: 45 steps of 16 per epoch). Fields:
# toolgen_model/config.py (ModelConfig, TrainConfig); anything not named keeps its default.
model:
  centre_modes: 3  # a Roll sheet near the dough's centre can be reached from either side (README, "Measured here")
train:
  epochs: 85
  learning_rate: 0.001
  min_learning_rate: 0.00001
  time_limit_min: 88  # a safety stop: the issue allows 90 minutes on this CPU

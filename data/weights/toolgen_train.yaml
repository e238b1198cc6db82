# Training configuration of the shipped weights (data/weights/toolgen.pt): `make train`.
# Fields: toolgen_model/config.py (ModelConfig, TrainConfig); anything not named keeps its default.
model: {}
train:
  epochs: 700
  time_limit_min: 80  # the issue's budget is 90 min on this 2-core CPU; resume with `make train` after a stop

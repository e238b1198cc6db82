# Training configuration of the shipped weights (data/weights/toolgen.pt): `make train`.
# Fields: toolgen_model/config.py (ModelConfig, TrainConfig); anything not named keeps its default.
model: {}
train:
  epochs: 400
  time_limit_min: 62  # the issue allows 90 min on this 2-core CPU; `make train` again resumes after a stop

# Training configuration of the shipped weights (data/weights/toolgen.pt), stage 1 of `make train`.
# Fields: toolgen_model/config.py (ModelConfig, TrainConfig); anything not named keeps its default.
model: {}
train:
  epochs: 400
  time_limit_min: 36.5  # the shipped run's stage 1 stopped here (epoch 281 of the 400-epoch cosine schedule)

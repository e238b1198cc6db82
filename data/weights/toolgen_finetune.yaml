# Stage 2 of `make train`: fine-tuning from stage 1's best weights with a new, lower cosine schedule
# (stage 1 had decayed to about 2.4e-4 when it stopped). Same model; anything not named keeps its default.
model: {}
train:
  epochs: 240
  learning_rate: 0.00025
  min_learning_rate: 0.00001
  time_limit_min: 45  # stage 1 + stage 2 stay within the 90 minutes the issue allows on this 2-core CPU

# Training configuration of `make train`'s candidate weights (data/weights/candidate/toolgen.pt), one stage from
# scratch on the 200-per-task demos of `make demos` (720 training demos: 45 steps of 16 per epoch). Its 2026-12-22
# run lost to the shipped weights in the simulator (data/weights/toolgen.md, Notes), which came from the two-stage
# recipe on 50 demos per task. Fields: toolgen_model/config.py (ModelConfig, TrainConfig); anything not named keeps
# its default.
model:
  centre_modes: 3  # a Roll sheet near the dough's centre can be reached from either side (README, "Measured here")
  rotation_modes: 4  # the source turned into the reset orientation (README, "G_reset's knife"; not yet run from scratch)
train:
  epochs: 85
  learning_rate: 0.001
  min_learning_rate: 0.00001
  time_limit_min: 88  # a safety stop: the issue allows 90 minutes on this CPU

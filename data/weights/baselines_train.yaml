# Training configuration of the shipped baselines (data/weights/baselines.pt: BC-E2E, BC-Joint, BC-Latent), trained
# together by `make train-baselines` on ToolGen's demos. Fields: toolgen_model/config.py (BaselineConfig,
# TrainConfig); anything not named keeps its default. The budget is ToolGen's class: about an hour here
# (720 training demos of the 200-per-task dataset: 45 steps per epoch at about 2 steps/s).
model: {}
train:
  epochs: 140
  time_limit_min: 60

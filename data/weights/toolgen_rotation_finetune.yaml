# Fine-tuning the shipped weights' G_reset with a source-rotation head (ModelConfig.rotation_modes): the real
# tool's points start the flow turned into a predicted reset orientation instead of its principal frame. D_score
# trains too (it shares G_reset's encoders); G_path keeps its weights. Fields: toolgen_model/config.py.
model:
  centre_modes: 3  # as the shipped weights
  rotation_modes: 4
train:
  trained_parts: [score, reset]
  epochs: 60
  learning_rate: 0.0005
  min_learning_rate: 0.00001
  time_limit_min: 40

# An example camera rig for docker/compose.yaml: three cameras around the table, as the simulator's virtual
# cameras stand (`toolgen perceive --synthetic DIR` writes it). Replace it with your cell's calibration (the
# format: src/toolgen_perception/rig.py) and point TOOLGEN_RIG at that file.
base_frame: panda_link0
cameras:
- name: cam0
  topic: /cam0/points
  frame_id: cam0
  translation: [0.9498, 0.0123, 0.5362]
  quaternion: [0.653, 0.6712, -0.2514, -0.2447]
- name: cam1
  topic: /cam1/points
  frame_id: cam1
  translation: [0.2531, 0.3724, 0.549]
  quaternion: [-0.2497, 0.9035, -0.3334, 0.1006]
- name: cam2
  topic: /cam2/points
  frame_id: cam2
  translation: [0.2979, -0.384, 0.5334]
  quaternion: [0.9093, -0.2221, 0.0832, -0.342]
workspace:
  min: [0.2, -0.3, -0.02]
  max: [0.8, 0.3, 0.3]
dough_position: [0.5, 0.0, 0.0]
exclude: []

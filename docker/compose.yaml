# ToolGen on the robot PC: the planner, executor and perception nodes, one container each, from the image that
# `make image` builds. Host networking and host IPC: DDS discovers over the host's interfaces and Fast DDS moves
# data between processes of one host through shared memory.
#
#   docker compose -f docker/compose.yaml up -d                      # loopback only (the default)
#   ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET ROS_DOMAIN_ID=7 \
#     TOOLGEN_RIG=/etc/toolgen/rig.yaml docker compose -f docker/compose.yaml up -d   # on the robot network
#
# Variables: ROS_AUTOMATIC_DISCOVERY_RANGE (LOCALHOST; SUBNET to reach the robot's network), ROS_DOMAIN_ID (42;
# the same for every ROS 2 process of the cell), TOOLGEN_RIG (the camera rig file, see toolgen_perception/rig.py),
# TOOLGEN_WEIGHTS (a folder holding toolgen.pt; default: the weights shipped with this checkout), TOOLGEN_IMAGE.
x-toolgen: &toolgen
  image: ${TOOLGEN_IMAGE:-localhost/toolgen:jazzy}
  network_mode: host
  ipc: host
  restart: unless-stopped
  environment:
    ROS_AUTOMATIC_DISCOVERY_RANGE: ${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
    ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-42}

services:
  planner:
    <<: *toolgen
    entrypoint: ["python", "-m", "toolgen_planner.node"]
    command: ["--ros-args", "-p", "weights:=/weights/toolgen.pt"]
    volumes:
      - ${TOOLGEN_WEIGHTS:-../data/weights}:/weights:ro

  executor:
    <<: *toolgen
    entrypoint: ["python", "-m", "toolgen_executor.node"]
    command: []

  perception:
    <<: *toolgen
    entrypoint: ["python", "-m", "toolgen_perception.node"]
    command: ["--ros-args", "-p", "rig:=/config/rig.yaml"]
    volumes:
      - ${TOOLGEN_RIG:-./rig.example.yaml}:/config/rig.yaml:ro

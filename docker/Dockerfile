# Deployment image on a full ROS 2 Jazzy install (apt), for the robot PC.
# Not built in CI (no Docker engine on the development machines); the wheel-based `make setup` is the
# tested path. Build: docker build -f docker/Dockerfile -t toolgen:jazzy .
FROM ros:jazzy-ros-base

RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-venv python3-pip libusb-1.0-0 libvulkan1 mesa-vulkan-drivers libgl1 libgomp1 \
        ros-jazzy-rmw-fastrtps-cpp \
    && rm -rf /var/lib/apt/lists/*

# Pass the PyTorch CPU wheel index here for a small image; empty = the default (CUDA) torch build.
ARG TORCH_INDEX_ARGS=""

WORKDIR /opt/toolgen
COPY . .
# Python dependencies that apt does not provide (ROS itself comes from apt in this image).
RUN python3 -m venv --system-site-packages /opt/toolgen/.venv \
    && /opt/toolgen/.venv/bin/pip install --no-cache-dir torch==2.13.0 ${TORCH_INDEX_ARGS} \
    && /opt/toolgen/.venv/bin/pip install --no-cache-dir numpy scipy taichi==1.7.4 open3d==0.20.0 \
        pytorch-kinematics==0.10.0 ruckig==0.19.4 rosbags==0.11.9 pyyaml \
    && /opt/toolgen/.venv/bin/pip install --no-cache-dir --no-deps -e .
RUN . /opt/ros/jazzy/setup.sh && cd ros2_ws && colcon build --merge-install

# On the robot network set the discovery range explicitly, e.g.
#   docker run --net=host -e ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET -e ROS_DOMAIN_ID=7 toolgen:jazzy
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
ENTRYPOINT ["/bin/bash", "-c", ". /opt/ros/jazzy/setup.sh && . /opt/toolgen/ros2_ws/install/setup.sh && exec /opt/toolgen/.venv/bin/toolgen \"$@\"", "--"]
CMD ["launch", "planner"]

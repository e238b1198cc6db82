"""Names of the graph's ROS interfaces, in one place: every node, client and test uses these.

Plain strings only (no message types), so pure cores and clients can name a service without importing its node.
"""

# Services and actions (absolute names).
PLAN_SERVICE = "/plan_tool_trajectory"
EXECUTE_ACTION = "/execute_tool_trajectory"

# Topics (relative, so a namespace or remap applies).
JOINT_STATES_TOPIC = "joint_states"
JOINT_COMMAND_TOPIC = "joint_command"
JOINT_TRAJECTORY_TOPIC = "joint_trajectory"
CARTESIAN_GOAL_TOPIC = "cartesian_goal"
DOUGH_CLOUD_TOPIC = "dough_cloud"
TOOL_CLOUD_TOPIC = "tool_cloud"
DOUGH_POSE_TOPIC = "dough_pose"
PERCEPTION_STATUS_TOPIC = "perception_status"
GOAL_CLOUD_TOPIC = "/goal_cloud"

# The Panda's arm joints, in chain order (sensor_msgs/JointState names).
PANDA_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))

"""Test stand-in for a robot: publishes /joint_states, following /joint_command exactly (a perfect arm).

Only for tests of the executor before the simulator bridge exists. Run: python tests/echo_robot.py [q1..q7]
"""

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import JointState

NAMES = [f"panda_joint{i}" for i in range(1, 8)]


class EchoRobot(Node):
    def __init__(self, q0):
        super().__init__("echo_robot")
        self.q = list(q0)
        self.pub = self.create_publisher(JointState, "joint_states", 10)
        self.create_subscription(JointState, "joint_command", self.on_command, 10)
        self.create_timer(0.01, self.publish)
        self.get_logger().info("echo robot ready")

    def on_command(self, msg):
        self.q = list(msg.position)

    def publish(self):
        msg = JointState(name=NAMES, position=self.q)
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(msg)


if __name__ == "__main__":
    rclpy.init()
    node = EchoRobot([float(v) for v in sys.argv[1:8]])
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()

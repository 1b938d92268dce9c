"""coord_nn_control.tools.echo prints a live topic as ``ros2 topic echo`` does."""
import os
import subprocess
import sys
import threading

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.node import Node

from msg_config import topics as T
from coord_nn_control.tools.echo import message_to_yaml


def test_message_to_yaml_layout():
    msg = T.wrench_msg([1.5, -2.0, 0.25], T.time_msg(0.5))
    assert message_to_yaml(msg).splitlines()[:8] == [
        "header:", "  stamp:", "    sec: 0", "    nanosec: 500000000", "  frame_id: world",
        "wrench:", "  force:", "    x: 1.5"]
    arr = message_to_yaml(T.markers_msg([np.zeros((2, 2))], np.ones((2, 2)), T.time_msg(0)))
    assert "markers:\n- header:\n    stamp:\n" in arr


def test_echo_prints_a_live_topic_once():
    env = {**os.environ, "ROS_DOMAIN_ID": "93"}
    ctx = Context()
    rclpy.init(context=ctx, domain_id=93)
    node = Node("publisher", context=ctx)
    pub = node.create_publisher(T.JOINT_STATE_TYPE, T.JOINT_STATES, T.STATE_QOS)
    stop = threading.Event()

    def publish():
        while not stop.wait(0.05):
            pub.publish(T.joint_state_msg(T.joint_names(2, 3), np.full((2, 3), 0.5),
                                          np.zeros((2, 3)), np.zeros((2, 3)), T.time_msg(1.0)))

    thread = threading.Thread(target=publish)
    thread.start()
    try:
        out = subprocess.run([sys.executable, "-m", "coord_nn_control.tools.echo", "joint_states",
                              "--once"], capture_output=True, text=True, timeout=60, env=env)
    finally:
        stop.set()
        thread.join()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[:3] == ["header:", "  stamp:", "    sec: 1"]
    assert "- arm2_joint3" in lines and lines[-1] == "---"
    assert lines[lines.index("position:") + 1] == "- 0.5"

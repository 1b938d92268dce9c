"""Parameter tables of the nodes' own settings (not physics or control, so not in the Section 5
file), with the rules spanning them. No rclpy here, so the documentation can list them."""
from __future__ import annotations

from typing import Any, Mapping

from msg_config.schema import Param, Rule, Table

#: The names of the interface, read by both nodes (so one ``/**`` section of a parameter file
#: configures both; docs/ros_interface.md shows one for a ros2_control cell). Empty lists
#: mean today's names for the number of arms m and joints per arm n of the physics
#: parameters; see :func:`msg_config.topics.interface`.
INTERFACE_PARAMS: tuple[Param, ...] = (
    Param("joint_names", (), "the m*n joint names, arm after arm, each arm's joints base to "
          "tip (the order of its command's values); a joint_states message may hold them in "
          "any order and other joints besides ([]: arm1_joint1 .. armM_jointN)",
          read_only=True),
    Param("joint_states_topic", "joint_states", "sensor_msgs/JointState of all arms' joints "
          "(ros2_control's joint_state_broadcaster: /joint_states)", read_only=True),
    Param("wrench_topics", (), "one geometry_msgs/WrenchStamped topic per arm: the wrench "
          "the arm exerts on the object, in world_frame (force_torque_sensor_broadcaster: "
          "<name>/wrench) ([]: armI/wrench)", read_only=True),
    Param("command_topics", (), "one std_msgs/Float64MultiArray topic per arm: its joint "
          "torques in joint_names order (a ros2_control effort controller: "
          "<controller_name>/commands) ([]: armI/effort_controller/commands)",
          read_only=True),
    Param("object_pose_topic", "object/pose", "geometry_msgs/PoseStamped of the object, in "
          "world_frame", read_only=True),
    Param("object_twist_topic", "object/twist", "geometry_msgs/TwistStamped of the object, "
          "in world_frame", read_only=True),
    Param("world_frame", "world", "frame_id of the pose, twist and wrenches: the simulator "
          "stamps them with it, the controller drops any other (counted as 'frame')",
          read_only=True),
)

#: Settings of the simulator node (coord_sim.node), on top of coord_sim.params.SIM_PARAMS.
SIMULATOR_NODE_PARAMS: tuple[Param, ...] = (
    Param("mode", "lockstep", "'lockstep': one step per set of commands; 'realtime': one "
          "step per timer tick with the latest commands held", choices=("lockstep", "realtime"),
          read_only=True),
    Param("start_subscribers", 1, "lockstep: state 0 is published once joint_states has at "
          "least this many matched subscribers (the controller; 2 with a recorder, which the "
          "graph may show only after the controller) besides the controller's other "
          "conditions", low=1, high=1000, read_only=True),
    Param("rate", 1000.0, "realtime: steps per wall-clock second (each advances time_step; "
          "rate * time_step is the real-time factor)", low=1e-3, high=1e5, read_only=True,
          unit="1/s"),
    Param("command_timeout", 0.1, "realtime: an arm whose last command is older than this "
          "(wall clock) is held", low=1e-6, read_only=True, unit="s"),
    Param("command_authority", "controller", "the one node whose commands the arms obey: a "
          "node name in the simulator's namespace or a fully qualified /namespace/name; while "
          "any other node (or an unidentified one) publishes on a command topic the whole "
          "chain is held and that topic's commands are dropped", read_only=True),
    Param("resume_quiet", 0.2, "after a foreign publisher left: its topic's commands are "
          "still dropped until the topic was silent this long (lock-step) or for this long "
          "(realtime); wall-clock time", low=0.0, high=60.0, read_only=True, unit="s"),
    Param("actuator_torque_limit", [600.0], "the simulator's own joint torque limit: every "
          "applied torque is clamped to abs(tau) <= this (one value, one per joint or one "
          "per joint of every arm; 0: no limit)", low=0.0, read_only=True, unit="N m"),
    Param("actuator_rate_limit", [60000.0], "the simulator's own limit on the change of a "
          "joint torque between consecutive steps: at most this times time_step per "
          "step (one value, one per joint or one per joint of every arm; 0: no limit)",
          low=0.0, read_only=True, unit="N m/s"),
    Param("hold_damping", 10.0, "safe hold: decay rate d of x_o'' = -d x_o'", low=0.0,
          read_only=True, unit="1/s"),
    Param("state_deadline", 0.02, "QoS deadline offered on the state topics (joint states, "
          "pose, twist, wrenches); a subscriber must request at least this (0: none)",
          low=0.0, read_only=True, unit="s"),
    Param("liveliness_lease", 0.5, "QoS automatic liveliness lease offered on the state "
          "topics; a subscriber must request at least this (0: infinite)", low=0.0,
          read_only=True, unit="s"),
    Param("publish_markers", True, "publish visualization markers", read_only=True),
    Param("marker_period", 20, "publish markers every this many steps", low=1,
          read_only=True),
)

#: Settings of the controller node (coord_nn_control.node), on top of CONTROLLER_PARAMS.
def _timeouts(v: Mapping[str, Any]) -> str | None:
    if 0 < v["fault_timeout"] < v["stale_timeout"]:
        return (f"fault_timeout ({v['fault_timeout']}) must not be shorter than stale_timeout "
                f"({v['stale_timeout']})")
    return None


#: Rules spanning several controller-node settings.
CONTROLLER_NODE_RULES: tuple[Rule, ...] = (
    Rule(("fault_timeout", "stale_timeout"),
         "`fault_timeout` >= `stale_timeout` unless `fault_timeout` is 0 (off)", _timeouts),
)

#: The rule between the two nodes' state QoS, for the documentation: what the controller
#: requests must be compatible with what the simulator offers (:func:`state_qos_mismatch`).
STATE_QOS_RULE = ("the controller's `state_deadline` and `liveliness_lease` are 0 (none, "
                  "infinite) or at least the simulator's")


#: What 0 means for each state QoS setting.
STATE_QOS_ZERO = {"state_deadline": "none", "liveliness_lease": "infinite"}


def state_qos_request_text(name: str, want: float, offer: float | None = None) -> str:
    """Why a request of ``want`` s for ``name`` (a key of :data:`STATE_QOS_ZERO`) does not
    match the offer (``offer`` s, 0: none or infinite; None: an offer the caller cannot see)
    and what to change: the one wording of :data:`STATE_QOS_RULE`."""
    zero = STATE_QOS_ZERO[name]
    if offer is None:
        offer_text = "the publisher's offer"
    else:
        offer_text = f"the offered {offer} s" if offer else f"the offered 0 ({zero})"
    return (f"a requested {name} of {want} s does not match {offer_text}: set {name} to "
            f"0 ({zero}) or at least the offer")


def state_qos_mismatch(offered: Mapping[str, Any], requested: Mapping[str, Any]) -> str | None:
    """Why a subscriber requesting ``requested`` (``state_deadline``, ``liveliness_lease``, s;
    0: none, infinite) does not match a publisher offering ``offered`` (0: none, infinite),
    or None: DDS matches a request of 0, or of at least a non-zero offer."""
    for name in STATE_QOS_ZERO:
        want, offer = requested[name], offered[name]
        if want and (not offer or want < offer):
            return state_qos_request_text(name, want, offer)
    return None


CONTROLLER_NODE_PARAMS: Table = Table((
    Param("max_measurement_age", 0.05, "under use_sim_time: drop measurements stamped more "
          "than this behind the node's clock (0: no check)", low=0.0, read_only=True, unit="s"),
    Param("max_future_stamp", 0.5, "drop measurements stamped more than this ahead of the "
          "node's clock (under use_sim_time the simulation clock, else the system clock), "
          "counted as 'future' (0: no check)", low=0.0, read_only=True, unit="s"),
    Param("stale_timeout", 0.1, "no complete measurement for this long (wall clock): "
          "publish the safe hold, adaptation frozen, until fresh measurements return (0: "
          "off; off while the simulator reports lock-step and after it reported done)",
          low=0.0, read_only=True, unit="s"),
    Param("fault_timeout", 0.5, "no complete measurement for this long (wall clock), or the "
          "joint_states publisher's liveliness lost: a latched fault; the hold stays until "
          "~/rearm (0: off)", low=0.0, read_only=True, unit="s"),
    Param("state_deadline", 0.0, "QoS deadline requested on the state topics (0: none, "
          "hears any publisher, e.g. ros2_control's SystemDefaultsQoS; else at least the "
          "publisher's offer, and a missed deadline is counted and triggers the hold)",
          low=0.0, read_only=True, unit="s"),
    Param("liveliness_lease", 0.0, "QoS automatic liveliness lease requested on the state "
          "topics (0: infinite, hears any publisher; else at least the publisher's offer)",
          low=0.0, read_only=True, unit="s"),
    Param("weights_file", "", "weight checkpoint (checkpoint.py format): written by "
          "~/save_weights, every checkpoint_period and at shutdown, restored at start "
          "('': no checkpoints)", read_only=True),
    Param("restore_weights", True, "start from weights_file if it holds a valid checkpoint "
          "(a rejected one is renamed to NAME.rejected-TIME, reported, and the configured "
          "initial weights are used)", read_only=True),
    Param("checkpoint_weight_bound", 1e4, "a checkpoint's weights are rejected when a "
          "family's deviation from the initial weights exceeds this times 1 + the initial "
          "norm (Frobenius; 0: no check)", low=0.0, read_only=True),
    Param("checkpoint_period", 1.0, "measurement time between periodic "
          "checkpoints (0: only on request and at shutdown)", low=0.0, read_only=True, unit="s"),
    Param("trajectory_topic", "object/trajectory", "trajectory_msgs/MultiDOFJointTrajectory "
          "of the object (one joint; x, y and yaw of each point's transform in world_frame): "
          "the controller follows it", read_only=True),
    Param("target_topic", "object/target", "geometry_msgs/PoseStamped in world_frame: the "
          "controller's reference goes to this pose within the reference limits",
          read_only=True),
    Param("status_period", 1.0, "wall-clock time between two 'status' events on "
          "controller/status (counters, cycles served)", low=0.01, read_only=True, unit="s"),
), CONTROLLER_NODE_RULES)

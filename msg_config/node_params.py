"""Parameter tables of the nodes' own settings (not physics or control, so not in the Section 5
file). No rclpy here, so the documentation can list them."""
from __future__ import annotations

from msg_config.schema import Param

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
          "rate * time_step is the real-time factor)", low=1e-3, high=1e5, read_only=True),
    Param("command_timeout", 0.1, "realtime: an arm whose last command is older than this "
          "(wall-clock s) is held", low=1e-6, read_only=True),
    Param("hold_damping", 10.0, "safe hold: decay rate d of x_o'' = -d x_o', 1/s", low=0.0,
          read_only=True),
    Param("state_deadline", 0.02, "QoS deadline offered on the state topics (joint states, "
          "pose, twist, wrenches), s; a subscriber must request at least this (0: none)",
          low=0.0, read_only=True),
    Param("liveliness_lease", 0.5, "QoS automatic liveliness lease offered on the state "
          "topics, s; a subscriber must request at least this (0: infinite)", low=0.0,
          read_only=True),
    Param("publish_markers", True, "publish visualization markers", read_only=True),
    Param("marker_period", 20, "publish markers every this many steps", low=1,
          read_only=True),
)

#: Settings of the controller node (coord_nn_control.node), on top of CONTROLLER_PARAMS.
CONTROLLER_NODE_PARAMS: tuple[Param, ...] = (
    Param("max_measurement_age", 0.05, "under use_sim_time: drop measurements stamped more "
          "than this behind the node's clock, s (0: no check)", low=0.0, read_only=True),
    Param("stale_timeout", 0.02, "no complete measurement for this long (wall-clock s; 20 "
          "cycles at 1 kHz): publish the safe hold, adaptation frozen, until fresh "
          "measurements return (0: off; off while the simulator reports lock-step)", low=0.0,
          read_only=True),
    Param("fault_timeout", 0.1, "no complete measurement for this long (wall-clock s), or the "
          "joint_states publisher's liveliness lost: a latched fault; the hold stays until "
          "~/rearm (0: off)", low=0.0, read_only=True),
    Param("state_deadline", 0.02, "QoS deadline requested on the state topics, s (at least "
          "the publisher's offer); a missed deadline is counted and triggers the hold (0: "
          "none, hears any publisher)", low=0.0, read_only=True),
    Param("liveliness_lease", 0.5, "QoS liveliness lease requested on the state topics, s (at "
          "least the publisher's offer; 0: infinite)", low=0.0, read_only=True),
    Param("weights_file", "", "weight checkpoint (checkpoint.py format): written by "
          "~/save_weights, every checkpoint_period and at shutdown, restored at start "
          "('': no checkpoints)", read_only=True),
    Param("restore_weights", True, "start from weights_file if it holds a valid checkpoint "
          "(a rejected one is renamed to NAME.rejected-TIME, reported, and the configured "
          "initial weights are used)", read_only=True),
    Param("checkpoint_weight_bound", 1e4, "a checkpoint's weights are rejected when a "
          "family's deviation from the initial weights exceeds this times 1 + the initial "
          "norm (Frobenius; 0: no check)", low=0.0, read_only=True),
    Param("checkpoint_period", 1.0, "seconds of measurement time between periodic "
          "checkpoints (0: only on request and at shutdown)", low=0.0, read_only=True),
    Param("status_period", 1.0, "wall-clock seconds between two 'status' events on "
          "controller/status (counters, cycles served)", low=0.01, read_only=True),
)

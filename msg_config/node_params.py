"""Parameter tables of the nodes' own settings (not physics or control, so not in the Section 5
file). No rclpy here, so the documentation can list them."""
from __future__ import annotations

from msg_config.schema import Param

#: Settings of the simulator node (coord_sim.node), on top of coord_sim.params.SIM_PARAMS.
SIMULATOR_NODE_PARAMS: tuple[Param, ...] = (
    Param("mode", "lockstep", "'lockstep': one step per set of commands; 'realtime': one "
          "step per timer tick with the latest commands held", choices=("lockstep", "realtime"),
          read_only=True),
    Param("rate", 1000.0, "realtime: steps per wall-clock second (each advances time_step; "
          "rate * time_step is the real-time factor)", low=1e-3, high=1e5, read_only=True),
    Param("command_timeout", 0.1, "realtime: an arm whose last command is older than this "
          "(wall-clock s) is held", low=1e-6, read_only=True),
    Param("hold_damping", 10.0, "safe hold: decay rate d of x_o'' = -d x_o', 1/s", low=0.0,
          read_only=True),
    Param("publish_markers", True, "publish visualization markers", read_only=True),
    Param("marker_period", 20, "publish markers every this many steps", low=1,
          read_only=True),
)

#: Settings of the controller node (coord_nn_control.node), on top of CONTROLLER_PARAMS.
CONTROLLER_NODE_PARAMS: tuple[Param, ...] = (
    Param("max_measurement_age", 0.05, "under use_sim_time: drop measurements stamped more "
          "than this behind the node's clock, s (0: no check)", low=0.0, read_only=True),
    Param("weights_file", "controller_weights.npz", "where ~/save_weights writes the weights "
          "(numpy .npz with arrays D, C, G)", read_only=True),
)

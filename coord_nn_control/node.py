"""The controller node: :class:`~coord_nn_control.controller.AdaptiveController` behind the
topics of :mod:`msg_config.topics`. Every number comes from the core; this module moves data.

Subscribes to ``joint_states``, ``armI/wrench`` and (when ``object_state_source`` is
``measured``) ``object/pose`` and ``object/twist``; pairs the messages of one instant by their
header stamps; runs one control step per complete set and publishes ``armI/effort_controller/
commands`` and ``controller/diagnostics``. Malformed input (wrong joint names or count,
non-finite values, a bad quaternion), stale stamps (older than ``max_measurement_age`` behind
the node's clock under ``use_sim_time``) and out-of-order stamps are dropped with a throttled
warning and counted in ``dropped``; no torque is computed from them. A complete instant is
answered once every command publisher is matched to a subscriber (a command published
earlier would be lost, and a lock-step simulator would wait for it forever); until then the
newest complete instant waits, and one superseded while waiting is counted as ``unmatched``.

Every controller parameter is a ROS parameter with a descriptor; runtime gains
(:data:`~coord_nn_control.controller.RUNTIME_GAINS`) may change while running and are validated
as a whole (a rejected change keeps the old values and says why); the rest is read-only.
Services ``~/reset_weights`` and ``~/save_weights`` (std_srvs/Trigger).
"""
from __future__ import annotations

import os
import sys
import tempfile
from collections import Counter

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_srvs.srv import Trigger

from coord_nn_control.controller import (RUNTIME_GAINS, ControllerInputError, Measurement,
                                         build_controller)
from coord_nn_control.params import CONTROLLER_PARAMS
from coord_sim.errors import CoordSimError
from msg_config import topics as T
from msg_config.node_params import CONTROLLER_NODE_PARAMS
from msg_config.node_main import run_node
from msg_config.ros_parameters import declare_table
from msg_config.schema import ParameterError

#: Incomplete instants kept while waiting for their other messages.
PENDING_STAMPS = 50
#: Seconds between checks whether the command publishers are matched while an instant waits.
MATCH_POLL = 0.005


class ControllerNode(Node):
    """The adaptive controller as a ROS 2 node (see the module docstring).

    Public attributes: ``controller`` (the core), ``fit`` (weight-fit errors), ``steps``
    (control steps done), ``dropped`` (Counter of dropped inputs by reason), ``last_output``.
    """

    def __init__(self, node_name: str = "controller", **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        try:
            self._configure()
        except BaseException:
            self.destroy_node()
            raise

    def _configure(self) -> None:
        params = declare_table(self, CONTROLLER_PARAMS)
        self.settings = declare_table(self, CONTROLLER_NODE_PARAMS)
        try:
            self.controller, info = build_controller(params)
        except (CoordSimError, ValueError) as exc:
            raise ParameterError(f"the controller parameters are invalid: {exc}") from None
        self.fit = info.get("fit")
        kin = self.controller.kin
        self._m, self._n = kin.m, kin.n
        self._names = T.joint_names(self._m, self._n)
        self.steps = 0
        self.dropped: Counter = Counter()
        self.last_output = None
        self._pending: dict[int, dict] = {}
        self._last_stamp = -1
        sub = self.create_subscription
        self._subs = [
            sub(T.JOINT_STATE_TYPE, T.JOINT_STATES, lambda m: self._on("joints", m), T.STATE_QOS),
            sub(T.POSE_TYPE, T.OBJECT_POSE, lambda m: self._on("pose", m), T.STATE_QOS),
            sub(T.TWIST_TYPE, T.OBJECT_TWIST, lambda m: self._on("twist", m), T.STATE_QOS),
            *(sub(T.WRENCH_TYPE, T.wrench_topic(i + 1), lambda m, i=i: self._on(i, m),
                  T.STATE_QOS) for i in range(self._m))]
        self.create_service(Trigger, "~/reset_weights", self._reset)
        self.create_service(Trigger, "~/save_weights", self._save)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # publishers last: a lock-step simulator starts once it sees the command publishers,
        # and by then every subscription above exists
        self._diag_pub = self.create_publisher(T.DIAGNOSTICS_TYPE, T.CONTROLLER_DIAGNOSTICS,
                                               T.STATE_QOS)
        self._cmd_pubs = [self.create_publisher(T.COMMAND_TYPE, T.command_topic(i + 1),
                                                T.COMMAND_QOS) for i in range(self._m)]
        self._waiting: tuple[int, dict] | None = None      # complete, awaiting matching
        self._match_timer = self.create_timer(MATCH_POLL, self._answer_waiting,
                                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._match_timer.cancel()

    # --- input ------------------------------------------------------------------------------
    def _drop(self, reason: str, text: str) -> None:
        self.dropped[reason] += 1
        self.get_logger().warning(f"dropped input ({reason}): {text} "
                                  f"[{sum(self.dropped.values())} dropped so far]",
                                  throttle_duration_sec=1.0)

    def _convert(self, key, msg):
        if key == "joints":
            q, dq, _ = T.joint_state_arrays(msg, self._names)
            return q, dq
        if key == "pose":
            return T.pose_array(msg)
        if key == "twist":
            return T.twist_array(msg)
        return T.wrench_array(msg)

    def _required(self) -> set:
        keys = {"joints", *range(self._m)}
        return keys | {"pose", "twist"} if self.controller.gains.measured_object else keys

    def _on(self, key, msg) -> None:
        stamp = T.time_nanoseconds(msg.header.stamp)
        if stamp <= self._last_stamp:
            self._drop("out_of_order", f"{key} stamped {stamp} ns, already at "
                       f"{self._last_stamp} ns")
            return
        if self.settings.max_measurement_age > 0 and self.get_parameter("use_sim_time").value:
            age = self.get_clock().now().nanoseconds - stamp
            if age > self.settings.max_measurement_age * 1e9:
                self._drop("stale", f"{key} is {age / 1e9:.4f} s old")
                return
        try:
            value = self._convert(key, msg)
        except T.MessageError as exc:
            self._drop("malformed", str(exc))
            return
        entry = self._pending.setdefault(stamp, {})
        entry[key] = value
        if self._required() <= entry.keys():
            self._complete(stamp, self._pending.pop(stamp))
        while len(self._pending) > PENDING_STAMPS:
            oldest = min(self._pending)
            self._pending.pop(oldest)
            self._drop("incomplete", f"instant {oldest} ns never completed")

    # --- control ----------------------------------------------------------------------------
    def _matched(self) -> bool:
        """Every command publisher matched, and every publisher to each subscriber the graph
        shows (a recorder too)."""
        return all(pub.get_subscription_count() > 0 for pub in self._cmd_pubs) and all(
            pub.get_subscription_count() >= self.count_subscribers(pub.topic_name)
            for pub in (*self._cmd_pubs, self._diag_pub))

    def _complete(self, stamp: int, entry: dict) -> None:
        if self._waiting is not None:
            self._drop("unmatched", f"instant {self._waiting[0]} ns superseded before the "
                       f"command publishers were matched")
            self._waiting = None
        if self._matched():
            self._control(stamp, entry)
        else:
            self._waiting = (stamp, entry)
            self._match_timer.reset()

    def _answer_waiting(self) -> None:
        if self._waiting is None:
            self._match_timer.cancel()
        elif self._matched():
            self._match_timer.cancel()
            waiting, self._waiting = self._waiting, None
            self._control(*waiting)

    def _control(self, stamp: int, entry: dict) -> None:
        for old in [s for s in self._pending if s < stamp]:
            self._pending.pop(old)
            self._drop("incomplete", f"instant {old} ns superseded")
        self._last_stamp = stamp
        q, dq = entry["joints"]
        meas = Measurement(stamp / 1e9, q, dq, np.array([entry[i] for i in range(self._m)]),
                           entry.get("pose"), entry.get("twist"))
        used = self.controller.weights             # the weights behind this step's torque
        try:
            out = self.controller.step(meas)
        except ControllerInputError as exc:
            self._drop("malformed", str(exc))
            return
        except CoordSimError as exc:
            self._drop("singular", str(exc))
            return
        for pub, tau in zip(self._cmd_pubs, out.tau):
            pub.publish(T.command_msg(tau))
        est = out.estimate
        self._diag_pub.publish(T.diagnostics_msg({
            "t": meas.t, "e_o": out.e_o, "de_o": out.de_o, "r_o": out.r_o, "u_M": out.u_M,
            "F_I": out.F_I, "e_I": out.e_I, "F_Ic": out.F_Ic,
            "norm_D_hat": np.linalg.norm(est.D), "norm_C_hat": np.linalg.norm(est.C),
            "norm_G_hat": np.linalg.norm(est.G),
            "norm_weights": used.norm() if used is not None else 0.0}, self._m, self._n))
        self.steps += 1
        self.last_output = out

    # --- parameters and services ------------------------------------------------------------
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters if p.name in RUNTIME_GAINS}
        others = [p.name for p in parameters if p.name not in RUNTIME_GAINS]
        table = {p.name for p in CONTROLLER_PARAMS}
        fixed = [name for name in others if name in table]
        if fixed:
            return SetParametersResult(successful=False,
                                       reason=f"{fixed} cannot change while running")
        if changes:
            try:
                self.controller.set_params(**{k: list(v) if not isinstance(v, (bool, int, float,
                                                                                 str)) else v
                                              for k, v in changes.items()})
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _reset(self, request, response):
        self.controller.reset()
        response.success, response.message = True, "weights reset to their initial values"
        return response

    def _save(self, request, response):
        weights = self.controller.weights
        path = self.settings.weights_file
        if weights is None:
            response.success, response.message = False, "this estimator has no weights"
            return response
        temporary = None
        try:
            directory = os.path.dirname(os.path.abspath(path))
            with tempfile.NamedTemporaryFile(dir=directory, suffix=".npz", delete=False) as f:
                temporary = f.name
                np.savez(f, D=weights.D, C=weights.C, G=weights.G)
                f.flush()
                os.fsync(f.fileno())
            os.chmod(temporary, 0o644)            # as a plain file would be, not 0600
            os.replace(temporary, path)
            fd = os.open(directory, os.O_RDONLY)    # make the rename itself durable
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:
            if temporary is not None and os.path.exists(temporary):
                os.unlink(temporary)          # a failed save leaves nothing behind
            response.success, response.message = False, f"cannot write {path}: {exc}"
            return response
        response.success, response.message = True, f"weights saved to {path}"
        return response


def main(args: list[str] | None = None) -> int:
    """Run the controller until shut down; exit status 2 for invalid parameters."""
    return run_node("controller", ControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())

"""What the controller node's services and parameter callback decide, without ROS: each
function takes the controller and the node's logic objects and returns ``(success,
message)``; the node (:mod:`coord_nn_control.node`) fills the response (docs/ros_graph.md)."""
from __future__ import annotations

import math
from collections import Counter
from typing import Any, Callable, Iterable

from coord_nn_control import checkpoint
from coord_nn_control.controller import RUNTIME_GAINS, AdaptiveController
from coord_nn_control.estimators import Weights
from coord_nn_control.node_logic import CheckpointWriter, SourceWatch, restore
from coord_nn_control.node_status import Report
from coord_nn_control.params import CONTROLLER_PARAMS
from msg_config.schema import ParameterError, ParamSet

_CONTROLLER_NAMES = frozenset(p.name for p in CONTROLLER_PARAMS)


def trigger(decide: Callable[[], tuple[bool, str]]) -> Callable[[Any, Any], Any]:
    """A Trigger service callback ``(request, response)`` answering with ``decide()``'s
    (success, message)."""
    def call(request: Any, response: Any) -> Any:
        response.success, response.message = decide()
        return response
    return call


def set_parameters(controller: AdaptiveController, parameters: Iterable[tuple[str, Any]],
                   start: Callable[[str], str]) -> tuple[bool, str]:
    """Parameters ``(name, value)`` set at run time: a controller parameter that is not a
    runtime gain refuses the whole set; the runtime gains change together (a ValueError of
    :meth:`AdaptiveController.set_params` refuses them); other names pass. ``start`` maps
    a ``reference_start`` to the one in force."""
    parameters = list(parameters)
    fixed = [name for name, _ in parameters
             if name not in RUNTIME_GAINS and name in _CONTROLLER_NAMES]
    if fixed:
        return False, f"{fixed} cannot change while running"
    changes = {name: value if isinstance(value, (bool, int, float, str)) else list(value)
               for name, value in parameters if name in RUNTIME_GAINS}
    if "reference_start" in changes:
        changes["reference_start"] = start(changes["reference_start"])
    try:
        if changes:
            controller.set_params(**changes)
    except ValueError as exc:
        return False, str(exc)
    return True, ""


def start_checkpoints(settings: ParamSet, controller: AdaptiveController,
                      counts: Counter) -> Report | None:
    """At start, with a ``weights_file``: check that it can be written (ParameterError if
    not) and, with ``restore_weights``, restore its weights into ``controller``; the event
    to report (None without a file)."""
    if not settings.weights_file:
        return None
    try:
        checkpoint.check_writable(settings.weights_file)
    except checkpoint.CheckpointError as exc:
        raise ParameterError(f"weights_file: {exc}") from None
    if not settings.restore_weights:
        return None
    weights, (event, text, level, fields) = restore(
        settings.weights_file, controller.estimator, settings.checkpoint_weight_bound, counts)
    if weights is not None:
        controller.set_weights(weights)
    return Report(event, text, level, fields=fields)


def checkpoint_args(weights_file: str, controller: AdaptiveController, t: float,
                    steps: int) -> tuple:
    """The arguments of :func:`coord_nn_control.checkpoint.save` for a checkpoint of the
    current weights (copied) at measurement time ``t`` (s; nan: none yet) after ``steps``."""
    w = controller.weights
    return (weights_file, controller.estimator, Weights(w.D.copy(), w.C.copy(), w.G.copy()),
            {"t": t if math.isfinite(t) else None, "steps": steps})


def save_weights(controller: AdaptiveController, weights_file: str, writer: CheckpointWriter,
                 args: Callable[[], tuple], counts: Counter) -> tuple[bool, str]:
    """``~/save_weights``: write a checkpoint of ``args()`` now; a failure counts in
    ``counts`` as ``failed``."""
    if controller.weights is None:
        return False, "this estimator has no weights"
    if not weights_file:
        return False, "no weights_file is configured"
    try:
        return True, f"weights saved to {writer.save_now(*args())}"
    except checkpoint.CheckpointError as exc:
        counts["failed"] += 1
        return False, str(exc)


def rearm(controller: AdaptiveController, watch: SourceWatch, now: int) -> tuple[bool, str]:
    """``~/rearm`` at steady time ``now`` (ns): clear the latched faults once the inputs are
    sound again (:meth:`SourceWatch.rearm_problems`)."""
    problems = watch.rearm_problems(now)
    if problems:
        return False, "not re-armed: " + "; ".join(problems)
    cause = controller.fault_status.first
    controller.clear_faults()
    watch.rearm()
    return True, "re-armed" + (f" (the fault was: {cause.message})" if cause else "")

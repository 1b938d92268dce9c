"""The controller node's spatial core (``scenario: ur5-pair``), without ROS: which case of
:data:`coord_nn_control.spatial_loop.CASES` the controller parameters select, the controller
of that case for the scenario's cell (:func:`build_spatial_controller`).

The node reads the spatial cell from the scenario parameters (URDF, tip frame, base and grasp
poses, box; :func:`coord_sim.scenario.spatial_cell`), ``time_step`` and ``gravity`` from the
shared ones; gains, trajectory, networks and guards are
:class:`~coord_nn_control.spatial_loop.SpatialScenario`'s (the offline spatial experiment's).
Of the controller table it reads only what picks the case (:func:`spatial_case`): estimator
``model`` is nominal-model, ``gravity`` pd-gravity; ``network`` with ``initial_weights``
nominal is adaptive or, with ``adapt`` false, non-adaptive, and from zero weights
adaptive-zero (zero without adaptation is refused). ``exact-model`` (the true Pinocchio model
as the estimate) has no parameters here and runs offline only.
"""
from __future__ import annotations

import numpy as np

from msg_config.schema import ParameterError, ParamSet

#: The cases the controller node runs in the spatial scenario.
NODE_CASES = ("adaptive", "non-adaptive", "adaptive-zero", "nominal-model", "pd-gravity")

#: Controller parameters of each case of :data:`NODE_CASES` (the launcher's overrides).
CASE_PARAMETERS = {
    "adaptive": {},
    "non-adaptive": {"adapt": False},
    "adaptive-zero": {"initial_weights": "zero"},
    "nominal-model": {"estimator": "model"},
    "pd-gravity": {"estimator": "gravity"},
}


def spatial_case(params: ParamSet) -> str:
    """The case of :data:`NODE_CASES` of controller parameters ``params`` (module table);
    ParameterError for network estimates from zero weights without adaptation."""
    if params.estimator == "model":
        return "nominal-model"
    if params.estimator == "gravity":
        return "pd-gravity"
    if params.initial_weights == "zero":
        if not params.adapt:
            raise ParameterError("scenario 'ur5-pair': initial_weights 'zero' with adapt "
                                 "false leaves no model estimate; no spatial case runs so")
        return "adaptive-zero"
    return "adaptive" if params.adapt else "non-adaptive"


def build_spatial_controller(params: ParamSet, scenario: ParamSet):
    """The spatial controller of controller parameters ``params`` and scenario parameters
    ``scenario`` (:func:`coord_nn_control.spatial_loop.build_spatial_controller` for the
    scenario's cell at period ``time_step``, the UR5's effort limits); returns
    ``(controller, info)`` with ``info["case"]``. ParameterError when the cell is invalid."""
    from coord_nn_control.spatial_loop import build_spatial_controller as build
    from coord_sim.scenario import spatial_cell

    case = spatial_case(params)
    try:
        cell = spatial_cell(scenario, params.gravity)
        controller, info = build(case, cell, dt=params.time_step)
        warm_up(cell, params.time_step, info["chain"])
    except (OSError, RuntimeError) as exc:
        raise ParameterError(f"the scenario parameters give no valid cell: {exc}") from None
    return controller, {**info, "case": case, "fit": None}


def warm_up(cell, dt: float, chain) -> None:
    """One step of a throwaway adaptive-zero controller of ``cell`` at its initial pose, at
    rest: the network law compiles now, not in the first control cycle (which a real-time
    plant would see as a gap in the commands)."""
    from coord_nn_control.controller import Measurement
    from coord_nn_control.spatial_loop import build_spatial_controller as build

    controller, _ = build("adaptive-zero", cell, chain=chain, dt=dt)
    q = chain.joint_positions(np.array(cell.x_o0))
    controller.step(Measurement(0.0, q, np.zeros_like(q), np.zeros((cell.m, 6))))


"""The controller node's spatial core (``scenario: ur5-pair``), without ROS: which case of
:data:`coord_nn_control.spatial_loop.CASES` the controller parameters select, the controller
of that case for the scenario's cell (:func:`build_spatial_controller`).

The node reads the spatial cell from the scenario parameters (URDF, tip frame, base and grasp
poses, box; :func:`coord_sim.scenario.spatial_cell`), ``time_step`` and ``gravity`` from the
shared ones; gains, trajectory, networks and guards are
:class:`~coord_nn_control.spatial_loop.SpatialScenario`'s (the offline spatial experiment's),
with the nominal model's scales of the scenario table.
Of the controller table it reads what picks the case (:func:`spatial_case`) and how the
reference starts (``reference_start``, ``reference_start_tolerance``): estimator
``model`` is nominal-model, or exact-model with ``nominal_box_scale`` and
``nominal_link_scale`` (scenario table) both 1; ``gravity`` is pd-gravity; ``network`` with
``initial_weights`` nominal is adaptive or, with ``adapt`` false, non-adaptive, and from zero
weights adaptive-zero (zero without adaptation is refused).
"""
from __future__ import annotations

import numpy as np

from coord_sim.errors import UnreachablePoseError
from msg_config.schema import ParameterError, ParamSet

#: The cases the controller node runs in the spatial scenario: every case of
#: :data:`coord_nn_control.spatial_loop.CASES`.
NODE_CASES = ("adaptive", "non-adaptive", "exact-model", "nominal-model", "pd-gravity",
              "adaptive-zero")

#: The controller parameters the spatial controller takes from the node's table: how its
#: reference starts (the rest are :func:`coord_nn_control.spatial_loop.spatial_parameters`).
START_PARAMETERS = ("reference_start", "reference_start_tolerance")

#: Why the spatial controller's reference cannot be changed (trajectory and target messages
#: are rejected, ``~/hold`` refused: :class:`~coord_nn_control.node_session.NodeSession`).
FIXED_REFERENCE = ("scenario ur5-pair: the box follows its fixed trajectory "
                   "(spatial_loop.BoxTrajectory)")

#: Controller parameters of each case of :data:`NODE_CASES` (the launcher's overrides).
CASE_PARAMETERS = {
    "adaptive": {},
    "non-adaptive": {"adapt": False},
    "exact-model": {"estimator": "model", "nominal_box_scale": 1.0, "nominal_link_scale": 1.0},
    "nominal-model": {"estimator": "model"},
    "pd-gravity": {"estimator": "gravity"},
    "adaptive-zero": {"initial_weights": "zero"},
}


def spatial_case(params: ParamSet, scenario: ParamSet) -> str:
    """The case of :data:`NODE_CASES` of controller parameters ``params`` (module table)
    and scenario parameters ``scenario``; ParameterError for network estimates from zero
    weights without adaptation."""
    if params.estimator == "model":
        exact = scenario.nominal_box_scale == scenario.nominal_link_scale == 1.0
        return "exact-model" if exact else "nominal-model"
    if params.estimator == "gravity":
        return "pd-gravity"
    if params.initial_weights == "zero":
        if not params.adapt:
            raise ParameterError("scenario 'ur5-pair': initial_weights 'zero' with adapt "
                                 "false leaves no model estimate; no spatial case runs so")
        return "adaptive-zero"
    return "adaptive" if params.adapt else "non-adaptive"


def spatial_settings(scenario: ParamSet):
    """:class:`~coord_nn_control.spatial_loop.SpatialScenario` with the nominal model's
    scales of scenario parameters ``scenario``."""
    from coord_nn_control.spatial_loop import SpatialScenario

    return SpatialScenario(nominal_box=float(scenario.nominal_box_scale),
                           nominal_links=float(scenario.nominal_link_scale))


def build_spatial_controller(params: ParamSet, scenario: ParamSet):
    """The spatial controller of controller parameters ``params`` and scenario parameters
    ``scenario`` (:func:`coord_nn_control.spatial_loop.build_spatial_controller` for the
    scenario's cell at period ``time_step``, the UR5's effort limits, the reference start of
    ``params``: :data:`START_PARAMETERS`); returns ``(controller, info)`` with
    ``info["case"]``. ParameterError when the cell is invalid."""
    from coord_nn_control.spatial_loop import build_spatial_controller as build
    from coord_sim.scenario import spatial_cell

    case = spatial_case(params, scenario)
    start = {name: params[name] for name in START_PARAMETERS}
    try:
        cell = spatial_cell(scenario, params.gravity)
        controller, info = build(case, cell, spatial_settings(scenario), dt=params.time_step,
                                 parameters=start)
        warm_up(cell, params.time_step, info["chain"])
    except (OSError, RuntimeError, UnreachablePoseError) as exc:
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


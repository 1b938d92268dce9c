"""The controller's parameter table (Section 5 defaults).

Kinematics (arm bases, link lengths, elbows, grasps) is known to the controller (Assumption
3.3) and shared with the simulator: those entries are the simulator's own :data:`SIM_PARAMS`
entries, so one parameter file section (``/**``) configures both nodes. The rules spanning
several entries (:data:`CONTROLLER_RULES`) are part of the table: every
:func:`controller_params`, the node's declare step and the parameter-file loader check them.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from coord_sim.arm import PAPER_P_HAT
from coord_sim.params import SIM_PARAMS
from msg_config.schema import Param, ParamSet, Rule, Table

#: Parameters both nodes read: the chain's kinematics and the control period.
SHARED_NAMES = ("arm_bases", "elbows", "link_lengths", "grasp_points", "grasp_angles",
                "gravity", "min_singular_value", "time_step")
SHARED_PARAMS = tuple(p for p in SIM_PARAMS if p.name in SHARED_NAMES)

#: Joints per arm (planar arms: n = 3, the object's degrees of freedom).
JOINTS = 3


def arm_count(values: Mapping[str, Any]) -> int:
    """m, the number of arms of ``arm_bases`` (x, y of each base)."""
    return len(values["arm_bases"]) // 2


def _internal_components(values: Mapping[str, Any]) -> int:
    """m*n, the number of internal-force components, for the arms of ``arm_bases``."""
    return JOINTS * arm_count(values)


def _singular_order(v: Mapping[str, Any]) -> str | None:
    if v["singular_hold"] > 0 and not v["singular_slowdown"] < v["singular_hold"]:
        return (f"singular_slowdown ({v['singular_slowdown']}) must be below singular_hold "
                f"({v['singular_hold']})")
    return None


def _K_I_size(v: Mapping[str, Any]) -> str | None:
    mn = _internal_components(v)
    if len(v["K_I"]) not in (1, mn):
        return f"K_I: expected 1 or {mn} values, got {len(v['K_I'])}"
    return None


def _F_Id_size(v: Mapping[str, Any]) -> str | None:
    mn = _internal_components(v)
    if len(v["desired_internal_force"]) != mn:
        return (f"desired_internal_force: expected {mn} values, got "
                f"{len(v['desired_internal_force'])}")
    return None


#: Rules spanning several controller parameters.
CONTROLLER_RULES: tuple[Rule, ...] = (
    Rule(("singular_slowdown", "singular_hold"),
         "`singular_slowdown` < `singular_hold` unless `singular_hold` is 0 (guard off)",
         _singular_order),
    Rule(("K_I", "arm_bases"), "`K_I` has 1 or m*n values (m arms of `arm_bases`, n = 3)",
         _K_I_size),
    Rule(("desired_internal_force", "arm_bases"),
         "`desired_internal_force` has m*n values (m arms of `arm_bases`, n = 3)", _F_Id_size),
)

CONTROLLER_PARAMS: Table = Table(SHARED_PARAMS + (
    # desired motion x_od(t) (Section 5) and internal force F_Id
    Param("trajectory_offset", [0.0, 0.75, 0.0], "x_od offset per axis (x, y, theta)",
          lengths=(3,), unit="m, m, rad"),
    Param("trajectory_amplitude", [-0.25, -0.25, 0.10], "x_od amplitude per axis of "
          "offset + amplitude cos(omega t + phase)", lengths=(3,), unit="m, m, rad"),
    Param("trajectory_omega", [math.pi] * 3, "x_od angular frequency per axis",
          lengths=(3,), unit="rad/s"),
    Param("trajectory_phase", [0.0, 0.0, -math.pi / 2], "x_od phase per axis",
          lengths=(3,), unit="rad"),
    # the reference generator (coord_nn_control.reference_generator, docs/reference.md)
    Param("reference_source", "paper", "active reference source: 'paper' (the sinusoid "
          "above) or 'hold' (stop where the reference is, within the limits); setting it "
          "switches bumplessly; 'trajectory' and 'target' come through the controller's API "
          "(messages)", choices=("paper", "hold")),
    Param("reference_start", "auto", "how the reference begins at the first tracking step: "
          "'stamp' (the paper's start: reference clock = measurement time, x_od(t) from "
          "t = 0); 'measured' (the clock starts at 0 then and the reference starts at the "
          "measured pose and velocity, blending into the source within the limits); 'auto': "
          "'stamp' when the first measurement is stamped 0 s and the object is within "
          "reference_start_tolerance of x_od(0), else 'measured'; the controller node takes "
          "'auto' as 'measured' while the simulator reports real time; a change applies at "
          "the next start of the reference clock", choices=("auto", "stamp", "measured")),
    Param("reference_start_tolerance", [0.1, 0.1], "'auto' start: largest distance of the "
          "object from x_od(0) that still counts as the paper's start: translation, rotation",
          low=0.0, lengths=(2,), read_only=True, unit="m, rad"),
    Param("reference_velocity_limit", [1.2, 0.5], "speed limits of the reference: "
          "translation norm(x', y'), rotation abs(theta'); planned motions (target, "
          "hold, blends, the measured start) stay within them and every trajectory, target "
          "and paper path is checked against them", low=1e-9, lengths=(2,), unit="m/s, rad/s"),
    Param("reference_acceleration_limit", [4.0, 2.0], "acceleration limits of the reference: "
          "translation, rotation", low=1e-9, lengths=(2,), unit="m/s^2, rad/s^2"),
    Param("reach_margin", 0.05, "feasibility check: every arm's wrist stays this far inside "
          "its reach (between abs(l1 - l2) and l1 + l2) along a reference path", low=0.0,
          read_only=True, unit="m"),
    Param("target_tolerance", [0.002, 0.01], "a target counts as reached when the reference "
          "is there and the measured object within this: translation, rotation",
          low=0.0, lengths=(2,), unit="m, rad"),
    Param("desired_internal_force", [0.0] * 6, "F_Id, stacked per arm (projected onto the "
          "null space of J_o^T)", unit="N, N, N m"),
    # motion control (34)
    Param("K_D", [20.0] * 3, "K_D, diagonal of the r_o feedback gain (34)", low=0.0,
          lengths=(3,)),
    Param("Lambda", [10.0] * 3, "Lambda, diagonal of the sliding-surface gain (27)", low=0.0,
          lengths=(3,), unit="1/s"),
    Param("k_s", 0.0, "sliding-mode gain k_s of k_s sgn(r_o) (34)", low=0.0),
    Param("boundary_layer", 0.0, "boundary-layer width: sgn(r) becomes sat(r / width) "
          "(Remark 4.4); 0 keeps sgn", low=0.0),
    # internal-force control (33)
    Param("K_I", [0.8], "K_I, diagonal internal-force gain (one value or one per F_I "
          "component)", low=0.0),
    Param("internal_force_law", "filtered", "'paper': F_Ic = F_Id + K_I e_I (33), unstable "
          "in a sampled loop for K_I >= 1; 'filtered': the same fixed point reached by a "
          "relaxation stable for any K_I", choices=("paper", "filtered")),
    # adaptation (35)-(37)
    Param("adapt", True, "weight adaptation on (35)-(37); off is the paper's non-adaptive case"),
    Param("gamma_D", 0.2, "Gamma_D of (35)", low=0.0),
    Param("gamma_C", 0.1, "Gamma_C of (36)", low=0.0),
    Param("gamma_G", 15.0, "Gamma_G of (37)", low=0.0),
    # the model estimate
    Param("estimator", "network", "'network': RBF networks (29)-(31); 'model': the "
          "analytic model with the nominal parameters; 'gravity': only its G_M (PD + gravity)",
          choices=("network", "model", "gravity"), read_only=True),
    Param("nominal_p", PAPER_P_HAT.tolist(), "nominal P^ (one arm or every arm), for the "
          "weight fit and the model estimators", read_only=True),
    Param("nominal_object_mass", 4.0, "nominal m^_o", low=1e-9, read_only=True, unit="kg"),
    Param("nominal_object_inertia", 0.8, "nominal I^_o", low=1e-9, read_only=True, unit="kg m^2"),
    # networks
    Param("nodes_D", 200, "nodes per D_M network", low=1, high=100000, read_only=True),
    Param("nodes_C", 200, "nodes per C_M network", low=1, high=100000, read_only=True),
    Param("nodes_G", 200, "nodes per G_M network", low=1, high=100000, read_only=True),
    Param("layout_D", "grid", "centre layout of the D_M networks",
          choices=("grid", "sobol", "halton"), read_only=True),
    Param("layout_C", "sobol", "centre layout of the C_M networks (6-D input)",
          choices=("grid", "sobol", "halton"), read_only=True),
    Param("layout_G", "grid", "centre layout of the G_M networks",
          choices=("grid", "sobol", "halton"), read_only=True),
    Param("variance", 10.0, "Gaussian variance v", low=1e-12, read_only=True),
    Param("variance_convention", "sigma2", "'sigma2': exp(-|z-c|^2/v); '2sigma2': "
          "exp(-|z-c|^2/(2v))", choices=("sigma2", "2sigma2"), read_only=True),
    Param("box_lower", [-0.4, 0.4, -0.2], "input box of x_o, lower corner", lengths=(3,),
          read_only=True, unit="m, m, rad"),
    Param("box_upper", [0.4, 1.1, 0.2], "input box of x_o, upper corner", lengths=(3,),
          read_only=True, unit="m, m, rad"),
    Param("velocity_box", [1.0, 1.0, 0.5], "input box of x_o': +- these", lengths=(3,),
          low=1e-9, read_only=True, unit="m/s, m/s, rad/s"),
    Param("centre_seed", 0, "seed of the low-discrepancy centre layouts", low=0,
          read_only=True),
    Param("initial_weights", "nominal", "'nominal': least-squares fit to the nominal model; "
          "'zero'", choices=("nominal", "zero"), read_only=True),
    Param("fit_ridge", 1e-8, "ridge of the weight fit, relative to trace(Phi^T Phi)/N",
          low=0.0, read_only=True),
    Param("fit_samples", 1500, "samples of the weight fit per family", low=10,
          read_only=True),
    # Remark 4.1
    Param("object_state_source", "measured", "'measured': x_o, x_o' from the object pose; "
          "'kinematics': from the reference arm's joints (Remark 4.1)",
          choices=("measured", "kinematics")),
    Param("network_input", "object", "'object': networks take x_o (and x_o'); 'joints': the "
          "reference arm's q (and q') (Remark 4.1)", choices=("object", "joints"),
          read_only=True),
    Param("reference_arm", 1, "arm (1-based) used by Remark 4.1", low=1, read_only=True),
    # safety guards (coord_nn_control.safety; docs/safety.md)
    Param("torque_limit", [300.0], "joint torque limit: every command is clamped to abs(tau) <= "
          "this (one value, one per joint or one per joint of every arm; 0: no limit)",
          low=0.0, read_only=True, unit="N m"),
    Param("torque_rate_limit", [30000.0], "limit on the change of a joint torque between "
          "consecutive commands: at most this times time_step per step (one value, one "
          "per joint or one per joint of every arm; 0: no limit)", low=0.0, read_only=True,
          unit="N m/s"),
    Param("singular_slowdown", 10.0, "condition number of J_e (worst arm) above which the "
          "reference slows down: its clock runs at s = (singular_hold - kappa) / "
          "(singular_hold - singular_slowdown)", low=1.0, read_only=True),
    Param("singular_hold", 30.0, "condition number of J_e (worst arm) from which the controller "
          "holds instead of tracking; 0 switches the slowdown and this hold off (J_e below "
          "min_singular_value still holds)", low=0.0, read_only=True),
    Param("hold_K_p", [2000.0, 2000.0, 200.0], "safe hold: stiffness K_hold_p of u_M = "
          "G^_M(x_hold) + K_hold_p (x_hold - x_o) - K_hold_d x_o' (the hold sags by the error "
          "of G^_M over K_hold_p)",
          low=0.0, lengths=(3,), unit="N/m, N/m, N m/rad"),
    Param("hold_K_d", [200.0, 200.0, 20.0], "safe hold: damping K_hold_d", low=0.0, lengths=(3,),
          unit="N s/m, N s/m, N m s/rad"),
    Param("hold_gravity", "initial", "safe hold: the weights G^_M(x_hold) comes from: "
          "'initial' (the fit to the nominal model, unaffected by what adaptation did; "
          "with initial_weights 'zero', which know no gravity, the current weights), "
          "'adapted' (the current weights, which after a violent transient may be far off)",
          choices=("initial", "adapted")),
    Param("hold_joint_damping", 20.0, "safe hold: joint damping K_hold_q, tau = (32) - "
          "K_hold_q q'; it scales with the arms' inertia near a singularity, where the "
          "object-space damping cannot stop them", low=0.0, unit="N m s/rad"),
    Param("latch_faults", True, "a fault latches the safe hold until clear_faults() "
          "(acknowledge); false: tracking resumes with the first clean step", read_only=True),
    Param("adaptation_robustness", "none", "remedy against weight drift: 'none' (the paper's "
          "(35)-(37)), 'sigma' (leakage), 'e_modification' (leakage times norm(r_o)), "
          "'projection' (deviation from the initial weights bounded), 'dead_zone'",
          choices=("none", "sigma", "e_modification", "projection", "dead_zone")),
    Param("sigma", 0.1, "'sigma': leakage rate of every weight towards its initial value, "
          "theta' = Gamma xi r - sigma (theta - theta0)", low=0.0, unit="1/s"),
    Param("e_modification_gain", 1.0, "'e_modification': theta' = Gamma xi r - nu norm(r_o) "
          "(theta - theta0)", low=0.0, unit="1/m"),
    Param("weight_bound", [5.0, 2.0, 30.0], "'projection': radius of each family's weight "
          "deviation norm(theta_F - theta0_F) (Frobenius) from its initial weights, for D, C, G "
          "(one value: all three)", low=0.0, lengths=(1, 3)),
    Param("dead_zone", 0.01, "'dead_zone': no adaptation while norm(r_o) (Euclidean) is "
          "below this; set it to the error that noise and disturbances alone cause", low=0.0),
), CONTROLLER_RULES)


def controller_params(overrides: Mapping[str, Any] | None = None) -> ParamSet:
    """Validated controller parameters: Section 5 defaults with ``overrides`` applied."""
    return ParamSet(CONTROLLER_PARAMS, overrides)

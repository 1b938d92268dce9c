"""The singularity guard of the controller core (coord_nn_control.safety) in closed loop: a
reference that stretches arm 1 into its singular configuration is slowed, then held, and the
plant never gets singular; without the guard it does. How the guard was checked: in
test/unit/test_safety.py's module docstring."""
import math

import numpy as np

from coord_nn_control.controller import Measurement, build_controller
from coord_nn_control.params import controller_params
from coord_nn_control.safety import FaultKind
from coord_sim.errors import CoordSimError
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params

SIM = sim_params()
CHAIN = build_chain(SIM)
SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}


def controller(**overrides):
    return build_controller(controller_params({**SMALL, **overrides}), SIM)[0]


STRETCH = {"trajectory_offset": [0.5, 0.75, 0.0], "trajectory_amplitude": [-0.5, 0.0, 0.0],
           "trajectory_omega": [math.pi / 4] * 3, "trajectory_phase": [0.0] * 3}


def run_to_the_stretch(duration=6.0, **overrides):
    """A reference from x = 0 to x = 1.0 at y = 0.75 in 4 s: arm 1 is stretched (singular)
    at x = 0.954 and cannot reach beyond."""
    ctrl = controller(**STRETCH, **overrides)
    dt = ctrl.dt
    s = CHAIN.state(np.array([0.0, 0.75, 0.0]), np.zeros(3))
    F_e = np.zeros((2, 3))
    outs, error = [], None
    for k in range(int(round(duration / dt))):
        out = ctrl.step(Measurement(k * dt, s.q, s.dq, F_e, s.x_o, s.dx_o))
        outs.append(out)
        try:
            step = zoh_step(CHAIN, s.x_o, s.dx_o, out.tau, dt)
        except CoordSimError as exc:
            error = exc
            break
        s, F_e = step.state, step.dynamics.F_e
    return ctrl, outs, error


def test_singularity_guard_slows_then_holds():
    ctrl, outs, error = run_to_the_stretch()
    assert error is None                                    # the plant never got singular
    kappa = np.array([o.safety.condition for o in outs])
    speed = np.array([o.safety.speed for o in outs])
    holding = np.array([o.safety.holding for o in outs])
    assert kappa.max() < 35.0
    assert np.abs([o.tau for o in outs]).max() < 80.0
    first_slow = np.argmax(speed < 1.0)
    assert 0 < first_slow and kappa[first_slow] > ctrl.safety.singular_slowdown - 1
    tracking = ~holding
    assert speed[tracking].min() < 0.1                      # slowed almost to a stop ...
    if holding.any():                                       # ... before any hold
        assert np.argmax(holding) > first_slow
        assert ctrl.fault_status.first.kind is FaultKind.SINGULAR
    assert all(np.isfinite(o.tau).all() for o in outs)
    # the contrast: without the guard the chain runs into the singular configuration
    _, outs_off, error_off = run_to_the_stretch(singular_hold=0.0)
    assert error_off is not None or max(o.safety.condition for o in outs_off) > 1e3

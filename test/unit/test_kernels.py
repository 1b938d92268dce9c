"""The compiled kernels equal the numpy implementation of the closed chain."""
import numpy as np
import pytest

from coord_sim.errors import SingularConfigurationError, UnreachablePoseError
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params

from cells import THREE_ARMS


CHAINS = {"paper": {}, "physical": {"arm_model": "physical"},
          "printed": {"coriolis": "printed"}, "three-arms": THREE_ARMS,
          "no-gravity": {"gravity": 0.0}}


def numpy_rk4(chain, y, tau, dt):
    """The classical RK4 step of the numpy chain (state, forward dynamics)."""
    def f(z):
        return np.concatenate([z[3:], chain.forward_dynamics(chain.state(z[:3], z[3:]),
                                                             tau).ddx_o])
    k1 = f(y)
    k2 = f(y + 0.5 * dt * k1)
    k3 = f(y + 0.5 * dt * k2)
    k4 = f(y + dt * k3)
    return y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@pytest.mark.parametrize("overrides", CHAINS.values(), ids=CHAINS.keys())
def test_compiled_state_and_dynamics_equal_numpy(overrides):
    chain = build_chain(sim_params(overrides))
    assert chain.kernel_parameters is not None
    rng = np.random.default_rng(8)
    for _ in range(20):
        x = np.array([-0.3, 0.55, -0.06]) + rng.uniform(-0.15, 0.15, 3)
        y = np.concatenate([x, rng.normal(scale=0.5, size=3)])
        tau = rng.normal(scale=20.0, size=(chain.m, 3))
        s_k, d_k, M_k = chain.sampled(y, tau)
        s = chain.state(y[:3], y[3:])
        d = chain.forward_dynamics(s, tau)
        M = chain.model(s)
        for name in ("D_M", "C_M", "G_M"):
            np.testing.assert_allclose(getattr(M_k, name), getattr(M, name), rtol=1e-12,
                                       atol=1e-12, err_msg=name)
        for name in ("q", "dq", "J_e", "dJ_e", "J_o", "dJ_o", "A", "dA"):
            np.testing.assert_allclose(getattr(s_k, name), getattr(s, name), rtol=0,
                                       atol=1e-12, err_msg=name)
        for name in ("ddx_o", "ddq", "F_e", "F_I"):
            np.testing.assert_allclose(getattr(d_k, name), getattr(d, name), rtol=1e-11,
                                       atol=1e-11, err_msg=name)
        np.testing.assert_allclose(chain.rk4(y, tau, 1e-3), numpy_rk4(chain, y, tau, 1e-3),
                                   rtol=0, atol=1e-14)


def test_compiled_errors_are_the_numpy_errors():
    chain = build_chain(sim_params())
    with pytest.raises(UnreachablePoseError, match="out of reach"):
        chain.rk4(np.array([0.0, 3.0, 0.0, 0, 0, 0]), np.zeros((2, 3)), 1e-3)
    wrist = np.array([-1.3 + 2.0 * np.cos(0.4), 2.0 * np.sin(0.4)])
    y = np.array([*(wrist + 0.4 * np.array([1.0, 0.0])), 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(SingularConfigurationError):
        chain.sampled(y, np.zeros((2, 3)))
    with pytest.raises(SingularConfigurationError):
        zoh_step(chain, y[:3], y[3:], np.zeros((2, 3)), 1e-3)

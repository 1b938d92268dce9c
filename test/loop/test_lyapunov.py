"""The Lyapunov function (39) of Section 4 in closed loop, on a plant the networks represent
exactly: it decreases by exactly the damping term, and a wrong adaptive law breaks that."""
import numpy as np

from coord_nn_control.controller import AdaptiveController
from coord_nn_control.estimators import NetworkEstimator, Weights
from coord_nn_control.params import controller_params
from coord_nn_control.rbf import RBFFamily
from coord_sim.params import build_chain, sim_params

X0 = np.array([-0.30, 0.55, -0.06])


def representable_plant(rng):
    """D_M, C_M, G_M that the networks represent exactly, with D_M' - 2 C_M skew-symmetric:
    D_M constant (one family of Gaussians so wide that xi = 1 to 1e-12), C_M with weights
    skew-symmetric in (k, j), G_M arbitrary."""
    lo, hi = np.array([-0.5, 0.3, -0.3]), np.array([0.5, 1.2, 0.3])
    fam_D = RBFFamily.from_box(lo, hi, 8, (3, 3), variance=1e12)
    fam_C = RBFFamily.from_box(np.r_[lo, -np.ones(3)], np.r_[hi, np.ones(3)], 20, (3, 3),
                               layout="sobol", variance=2.0)
    fam_G = RBFFamily.from_box(lo, hi, 8, 3, variance=0.5)
    D0 = np.array([[8.0, 0.5, 0.3], [0.5, 6.0, 0.2], [0.3, 0.2, 1.5]])
    WC = rng.normal(scale=0.5, size=fam_C.weight_shape)
    true = Weights(np.repeat(D0[..., None] / 8, 8, axis=2), WC - WC.transpose(1, 0, 2),
                   rng.normal(scale=3.0, size=fam_G.weight_shape))
    return (fam_D, fam_C, fam_G), true


def test_lyapunov_function_decreases_by_exactly_the_damping_term():
    rng = np.random.default_rng(11)
    families, true = representable_plant(rng)
    fam_D, fam_C, fam_G = families
    zero = Weights(fam_D.zeros(), fam_C.zeros(), fam_G.zeros())
    gammas = (0.5, 0.5, 5.0)
    p = controller_params({"gamma_D": gammas[0], "gamma_C": gammas[1], "gamma_G": gammas[2]})
    ctrl = AdaptiveController(p, NetworkEstimator(*families, zero), build_chain(sim_params()),
                              1e-3)
    q = np.zeros((2, 3))
    K_D = np.asarray(p.K_D)
    n_w = zero.flat().size

    def plant(x, dx):
        xi_C = fam_C.activations(np.r_[x, dx])
        return (fam_D.evaluate_at(true.D, x), fam_C.evaluate(true.C, xi_C) @ dx
                + fam_G.evaluate_at(true.G, x))

    def rhs(t, z):
        x, dx, w = z[:3], z[3:6], zero.unflat(z[6:6 + n_w])
        _, _, _, r, u_M, _, rates = ctrl.motion(t, x, dx, q, q, w)
        D, h = plant(x, dx)
        return np.concatenate([dx, np.linalg.solve(D, u_M - h), rates.flat(), [r @ (K_D * r)]])

    def lyapunov(t, z):
        x, dx, w = z[:3], z[3:6], zero.unflat(z[6:6 + n_w])
        _, _, _, r, _, _, _ = ctrl.motion(t, x, dx, q, q, w)
        V = 0.5 * r @ plant(x, dx)[0] @ r
        for g, wt, wh in zip(gammas, (true.D, true.C, true.G), (w.D, w.C, w.G)):
            V += 0.5 * np.sum((wt - wh) ** 2) / g
        return V

    z, dt = np.concatenate([X0, np.zeros(3), zero.flat(), [0.0]]), 1e-3
    V0, Vs, dissipated = lyapunov(0.0, z), [], []
    for k in range(2000):
        t = k * dt
        k1 = rhs(t, z)
        k2 = rhs(t + dt / 2, z + dt / 2 * k1)
        k3 = rhs(t + dt / 2, z + dt / 2 * k2)
        k4 = rhs(t + dt, z + dt * k3)
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Vs.append(lyapunov(t + dt, z))
        dissipated.append(z[-1])
    Vs, dissipated = np.array(Vs), np.array(dissipated)
    assert np.all(np.diff(Vs) <= 1e-9 * V0)                       # non-increasing
    np.testing.assert_allclose(Vs + dissipated, V0, rtol=1e-7)     # dV/dt = -r^T K_D r
    assert dissipated[-1] > 0.05 * V0                              # and it really dissipated
    assert np.linalg.norm(z[6:6 + n_w]) > 1.0                      # the weights moved


def test_lyapunov_identity_fails_with_a_wrong_adaptive_law():
    """The identity above is sharp: flipping one index of (36) breaks it."""
    rng = np.random.default_rng(11)
    families, true = representable_plant(rng)
    fam_D, fam_C, fam_G = families
    zero = Weights(fam_D.zeros(), fam_C.zeros(), fam_G.zeros())

    class Transposed(NetworkEstimator):
        def rates(self, est, r, xr1, xr2, gammas):
            good = super().rates(est, r, xr1, xr2, gammas)
            return Weights(good.D, good.C.transpose(1, 0, 2), good.G)

    p = controller_params({"gamma_C": 5.0})
    ctrl = AdaptiveController(p, Transposed(*families, zero), build_chain(sim_params()), 1e-3)
    q = np.zeros((2, 3))
    x, dx, w = X0 + 0.02, np.array([0.3, -0.2, 0.4]), zero
    _, _, _, r, u_M, est, rates = ctrl.motion(0.3, x, dx, q, q, w)
    # dV/dt = r^T (D r' + C r) + sum (theta~ / Gamma) . (-theta^') evaluated by hand
    D = fam_D.evaluate_at(true.D, x)
    Ct = fam_C.evaluate_at(true.C, np.r_[x, dx])
    G = fam_G.evaluate_at(true.G, x)
    ref = ctrl.reference(0.3)
    xr2 = ref.ddx + ctrl.gains.Lambda * (ref.dx - dx)
    ddx = np.linalg.solve(D, u_M - Ct @ dx - G)
    dr = xr2 - ddx
    dV = r @ (D @ dr) + sum(np.sum((wt - wh) * (-rt)) / g for g, wt, wh, rt in zip(
        (p.gamma_D, p.gamma_C, p.gamma_G), (true.D, true.C, true.G), (w.D, w.C, w.G),
        (rates.D, rates.C, rates.G)))
    assert abs(dV + r @ (np.asarray(p.K_D) * r)) > 1e-3

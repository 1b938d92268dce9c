"""Tests of the Gaussian RBF networks (coord_nn_control/rbf.py), eqs (1)-(4), (29)-(31), (35)-(37)."""
from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest

from coord_nn_control.rbf import (RBFFamily, RBFInputError, box_samples, centres, fit_weights,
                                  grid_axis_counts, grid_centres, qmc_centres)

LO3, HI3 = np.array([-0.5, 0.5, -0.4]), np.array([0.5, 1.5, 0.4])
LO6, HI6 = np.r_[LO3, -1.0, -1.0, -0.5], np.r_[HI3, 1.0, 1.0, 0.5]


# --------------------------------------------------------------------------- references
def gaussian_reference(z, centres_, variance, convention):
    """xi_i = exp(-|z - c_i|^2 / s), s = v or 2 v, one node at a time."""
    s = variance if convention == "sigma2" else 2.0 * variance
    return np.array([math.exp(-sum((zi - ci) ** 2 for zi, ci in zip(z, c)) / s)
                     for c in centres_])


def gl_product_reference(theta, xi_gl):
    """Eq (4) literally: element (k, j) is theta_kj^T xi_kj, one element and node at a time.

    ``theta`` and ``xi_gl`` are GL matrices given as nested lists of vectors."""
    if not isinstance(theta[0][0], list):  # GL column vector: a list of weight vectors
        return np.array([math.fsum(t * x for t, x in zip(tk, xk))
                         for tk, xk in zip(theta, xi_gl)])
    return np.array([[math.fsum(t * x for t, x in zip(tkj, xkj))
                      for tkj, xkj in zip(tk, xk)] for tk, xk in zip(theta, xi_gl)])


def as_gl(weights):
    """Weight array (n, m, N) / (n, N) -> GL matrix / column vector as nested lists."""
    if weights.ndim == 2:
        return [list(w) for w in weights]
    return [[list(w) for w in row] for row in weights]


def adaptive_law_reference(gamma, xi, r, v=None):
    """Eqs (35)-(37) with Gamma = gamma I, one weight at a time."""
    n, big_n = len(r), len(xi)
    if v is None:
        return np.array([[gamma * xi[i] * r[k] for i in range(big_n)] for k in range(n)])
    return np.array([[[gamma * xi[i] * v[j] * r[k] for i in range(big_n)]
                      for j in range(len(v))] for k in range(n)])


def cos_target(z):
    """A smooth 3x3 matrix function of x_o: cos of linear combinations of the inputs."""
    a = np.array([[0.3, 0.2, 0.1], [0.1, 0.4, -0.2], [-0.2, 0.1, 0.5]])
    return np.stack([np.stack([1.0 + 0.5 * np.cos(z @ (a[k] + 0.5 * a[j])) for j in range(3)],
                              axis=-1) for k in range(3)], axis=1)


# --------------------------------------------------------------------------- activations
@pytest.mark.parametrize("convention", ["sigma2", "2sigma2"])
@pytest.mark.parametrize("variance", [10.0, 0.3])
def test_activations_equal_gaussian_formula(convention, variance):
    fam = RBFFamily.from_box(LO6, HI6, 50, (3, 3), layout="sobol", variance=variance,
                             convention=convention, seed=4)
    rng = np.random.default_rng(1)
    zs = rng.uniform(LO6 - 1.0, HI6 + 1.0, size=(7, 6))  # also outside the box
    for z in zs:
        ref = gaussian_reference(z, fam.centres, variance, convention)
        np.testing.assert_allclose(fam.activations(z), ref, rtol=1e-12, atol=1e-300)
    batch = fam.activations(zs)
    assert batch.shape == (7, 50)
    np.testing.assert_allclose(batch, [fam.activations(z) for z in zs], rtol=1e-12)


def test_activation_values_at_known_distances():
    c = np.array([[0.0, 0.0, 0.0], [math.sqrt(10.0), 0.0, 0.0]])
    z = np.zeros(3)
    np.testing.assert_allclose(RBFFamily(c, 3).activations(z), [1.0, math.exp(-1.0)],
                               rtol=1e-15)
    np.testing.assert_allclose(RBFFamily(c, 3, convention="2sigma2").activations(z),
                               [1.0, math.exp(-0.5)], rtol=1e-15)


def test_inputs_outside_the_box_are_fine():
    fam = RBFFamily.from_box(LO3, HI3, 27, 3)
    w = np.random.default_rng(2).normal(size=fam.weight_shape)
    xi = fam.activations(HI3 + 3.0)
    assert np.all((xi > 0) & (xi < 1))
    assert np.all(np.isfinite(fam.evaluate(w, xi)))
    far = fam.activations(np.full(3, 1e6))  # underflows to exactly zero, not NaN
    np.testing.assert_array_equal(fam.evaluate(w, far), np.zeros(3))


# --------------------------------------------------------------------------- GL product
@pytest.mark.parametrize("out_shape,n_nodes,d", [((3, 3), 216, 3), ((3, 3), 200, 6),
                                                 ((3,), 200, 3), ((2, 4), 7, 2),
                                                 ((1,), 1, 1), ((4, 1), 33, 5)])
def test_gl_product_equals_per_element_loop(out_shape, n_nodes, d):
    rng = np.random.default_rng(n_nodes + d)
    fam = RBFFamily(rng.uniform(-1, 1, size=(n_nodes, d)), out_shape, variance=2.0)
    for _ in range(3):
        theta = rng.normal(size=fam.weight_shape) * rng.uniform(0.1, 10.0)
        z = rng.uniform(-1.5, 1.5, size=d)
        xi = fam.activations(z)
        # every element of the GL matrix {Xi} is the same xi (shared centres)
        xi_gl = [xi] * out_shape[0] if len(out_shape) == 1 else \
            [[xi] * out_shape[1] for _ in range(out_shape[0])]
        ref = gl_product_reference(as_gl(theta), xi_gl)
        got = fam.evaluate(theta, xi)
        assert got.shape == out_shape
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(theta).max())
    zs = rng.uniform(-1.5, 1.5, size=(5, d))
    batch = fam.evaluate(theta, fam.activations(zs))
    assert batch.shape == (5,) + out_shape
    for z, b in zip(zs, batch):
        np.testing.assert_allclose(b, fam.evaluate_at(theta, z), rtol=1e-12, atol=1e-12)


def test_paper_shaped_families_give_matrices_and_vector():
    d_fam = RBFFamily.from_box(LO3, HI3, 200, (3, 3))
    c_fam = RBFFamily.from_box(LO6, HI6, 200, (3, 3), layout="halton", seed=7)
    g_fam = RBFFamily.from_box(LO3, HI3, 200, 3)
    x, xd = np.array([0.1, 1.0, 0.05]), np.array([0.2, -0.1, 0.3])
    assert d_fam.evaluate(d_fam.zeros(), d_fam.activations(x)).shape == (3, 3)
    assert c_fam.evaluate(c_fam.zeros(), c_fam.activations(np.r_[x, xd])).shape == (3, 3)
    np.testing.assert_array_equal(g_fam.evaluate(g_fam.zeros(), g_fam.activations(x)),
                                  np.zeros(3))
    assert (d_fam.n_nodes, d_fam.dim, c_fam.n_nodes, c_fam.dim) == (216, 3, 200, 6)
    assert g_fam.weight_shape == (3, 216) and c_fam.weight_shape == (3, 3, 200)


# --------------------------------------------------------------------------- adaptive laws
@pytest.mark.parametrize("out_shape,d", [((3, 3), 3), ((3, 3), 6), ((3,), 3), ((2, 5), 4)])
def test_update_direction_equals_adaptive_laws(out_shape, d):
    rng = np.random.default_rng(d * 10 + len(out_shape))
    fam = RBFFamily(rng.uniform(-1, 1, size=(40, d)), out_shape)
    xi = fam.activations(rng.normal(size=d))
    r = rng.normal(size=out_shape[0])
    gamma = 3.7
    if len(out_shape) == 2:
        v = rng.normal(size=out_shape[1])  # x_or'' for (35), x_or' for (36)
        got = gamma * fam.update_direction(xi, r, v)
        ref = adaptive_law_reference(gamma, xi, r, v)
    else:
        got = gamma * fam.update_direction(xi, r)  # (37)
        ref = adaptive_law_reference(gamma, xi, r)
    assert got.shape == fam.weight_shape
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=0)


def test_update_direction_is_weight_gradient_of_bilinear_form():
    """r_k v_j xi is the gradient of r^T [Theta^T . Xi] v with respect to theta_kj."""
    rng = np.random.default_rng(5)
    fam = RBFFamily.from_box(LO3, HI3, 27, (3, 3))
    xi = fam.activations(np.array([0.1, 0.9, 0.2]))
    r, v, dtheta = rng.normal(size=3), rng.normal(size=3), rng.normal(size=fam.weight_shape)
    # d/dtheta of r^T [Theta^T . Xi] v, contracted with dtheta, in two ways
    lhs = r @ fam.evaluate(dtheta, xi) @ v
    rhs = np.sum(fam.update_direction(xi, r, v) * dtheta)
    assert lhs == pytest.approx(rhs, rel=1e-12)


# --------------------------------------------------------------------------- centres
@pytest.mark.parametrize("count,d,expected", [(200, 3, (6, 6, 6)), (200, 6, (3, 3, 3, 2, 2, 2)),
                                              (50, 3, (4, 4, 3)), (64, 3, (4, 4, 4)),
                                              (150, 3, (6, 5, 5)), (1, 3, (1, 1, 1)),
                                              (10, 1, (10,)), (7, 2, (3, 2))])
def test_grid_axis_count_rule(count, d, expected):
    assert grid_axis_counts(count, d) == expected
    # brute force: no balanced grid (axis counts k or k+1) is closer to count
    best = min(abs(math.prod(p) - count) for k in range(1, count + 1) for a in range(d + 1)
               for p in [(k + 1,) * a + (k,) * (d - a)])
    assert abs(math.prod(expected) - count) == best


def test_grid_extra_points_go_to_widest_axes():
    assert grid_axis_counts(150, 3, widths=[1.0, 3.0, 2.0]) == (5, 6, 5)
    assert grid_axis_counts(180, 3, widths=[1.0, 3.0, 2.0]) == (5, 6, 6)
    c = grid_centres([0, 0, 0], [1, 3, 2], 150)
    assert [len(np.unique(c[:, i])) for i in range(3)] == [5, 6, 5]


@pytest.mark.parametrize("lo,hi,count", [(LO3, HI3, 200), (LO6, HI6, 200), ([0, -2], [1, 2], 12)])
def test_grid_centres_cover_box_corners_and_are_even(lo, hi, count):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = grid_centres(lo, hi, count)
    per_axis = grid_axis_counts(count, lo.size, hi - lo)
    assert c.shape == (math.prod(per_axis), lo.size)
    rows = {tuple(row) for row in c}
    assert len(rows) == len(c)
    for corner in itertools.product(*zip(lo, hi)):
        assert tuple(corner) in rows  # exact, not approximately
    np.testing.assert_array_equal(c.min(axis=0), lo)
    np.testing.assert_array_equal(c.max(axis=0), hi)
    for i, k in enumerate(per_axis):
        values = np.unique(c[:, i])
        assert len(values) == k
        np.testing.assert_allclose(np.diff(values), (hi[i] - lo[i]) / (k - 1), rtol=1e-12)


def test_grid_explicit_counts_and_single_point_axis():
    c = grid_centres([0, 0], [1, 4], [1, 3])
    np.testing.assert_array_equal(c, [[0.5, 0.0], [0.5, 2.0], [0.5, 4.0]])


@pytest.mark.parametrize("method", ["sobol", "halton"])
def test_qmc_centres_inside_box_and_reproducible(method):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        c = qmc_centres(LO6, HI6, 200, seed=11, method=method)
    assert c.shape == (200, 6)
    assert np.all(c >= LO6) and np.all(c <= HI6)
    np.testing.assert_array_equal(c, qmc_centres(LO6, HI6, 200, seed=11, method=method))
    np.testing.assert_array_equal(c, centres(method, LO6, HI6, 200, seed=11))
    assert not np.allclose(c, qmc_centres(LO6, HI6, 200, seed=12, method=method))
    # spans the box: every axis' range is covered to within a few percent
    span = (c.max(axis=0) - c.min(axis=0)) / (HI6 - LO6)
    assert np.all(span > 0.97)
    # far more uniform than pseudo-random points of the same size (centred L2 discrepancy)
    from scipy.stats import qmc
    unit = (c - LO6) / (HI6 - LO6)
    rand = np.random.default_rng(0).uniform(size=(200, 6))
    assert qmc.discrepancy(unit) < 0.5 * qmc.discrepancy(rand)
    assert not np.allclose(qmc_centres(LO6, HI6, 50, 11, "sobol"),
                           qmc_centres(LO6, HI6, 50, 11, "halton"))


def test_box_samples_reproducible_in_box():
    s = box_samples(LO3, HI3, 1000, seed=3)
    assert s.shape == (1000, 3) and np.all((s >= LO3) & (s <= HI3))
    np.testing.assert_array_equal(s, box_samples(LO3, HI3, 1000, seed=3))


# --------------------------------------------------------------------------- fitting
def test_fit_recovers_representable_function_paper_variance():
    fam = RBFFamily.from_box(LO3, HI3, 27, (3, 3))  # variance 10: Gram nearly singular
    true_w = np.random.default_rng(8).normal(size=fam.weight_shape)
    target = lambda z: fam.evaluate_at(true_w, z)  # noqa: E731
    samples = box_samples(LO3, HI3, 512, seed=1)
    w, rep = fit_weights(fam, target, samples)
    assert rep.gram_condition > 1e14
    assert rep.val_rel_rms < 1e-4 and rep.rel_rms < 1e-4
    w, rep = fit_weights(fam, target, samples, ridge=1e-12)
    assert rep.val_rel_rms < 1e-6


def test_fit_recovers_weights_when_well_conditioned():
    """Narrow Gaussians: the Gram is well conditioned and the weights themselves come back,
    which also checks the element/node layout of the solved weight array."""
    fam = RBFFamily.from_box(LO3, HI3, 27, (3, 2), variance=0.05, convention="2sigma2")
    true_w = np.random.default_rng(9).normal(size=fam.weight_shape)
    w, rep = fit_weights(fam, lambda z: fam.evaluate_at(true_w, z),
                         box_samples(LO3, HI3, 512, seed=2), ridge=0.0)
    phi = np.array([gaussian_reference(p, fam.centres, 0.1, "sigma2")
                    for p in box_samples(LO3, HI3, 512, seed=2)])
    eig = np.linalg.eigvalsh(phi.T @ phi)
    assert rep.gram_condition == pytest.approx(eig[-1] / eig[0], rel=1e-8)
    assert rep.gram_condition < 1e4 and rep.ridge == 0.0
    np.testing.assert_allclose(w, true_w, atol=1e-9)
    assert rep.val_max_abs < 1e-10
    gfam = RBFFamily(fam.centres, 4, variance=0.05, convention="2sigma2")
    true_g = np.random.default_rng(10).normal(size=gfam.weight_shape)
    w, _ = fit_weights(gfam, lambda z: gfam.evaluate_at(true_g, z),
                       box_samples(LO3, HI3, 512, seed=2), ridge=0.0)
    np.testing.assert_allclose(w, true_g, atol=1e-9)


def test_fit_smooth_function_reports_correct_errors():
    fam = RBFFamily.from_box(LO3, HI3, 200, (3, 3))
    samples = box_samples(LO3, HI3, 600, seed=5)
    val = box_samples(LO3, HI3, 300, seed=6, method="halton")
    w, rep = fit_weights(fam, cos_target, samples, ridge=1e-8, validation=val)
    assert w.shape == fam.weight_shape
    assert rep.val_rel_rms < 1e-3  # a smooth function is well within reach

    def errors(z):  # independent recomputation: eq (4) as one sum over the nodes per element
        xi = np.array([fam.activations(p) for p in z])
        err = np.einsum("kjn,sn->skj", w, xi) - cos_target(z)
        y = cos_target(z)
        rms = math.sqrt(np.sum(err ** 2) / err.size)
        return rms, np.abs(err).max(), rms / math.sqrt(np.sum(y ** 2) / y.size), err

    rms, mx, rel, _ = errors(samples)
    v_rms, v_mx, v_rel, v_err = errors(val)
    assert (rep.n_samples, rep.n_validation) == (600, 300)
    for got, ref in [(rep.rms, rms), (rep.max_abs, mx), (rep.rel_rms, rel),
                     (rep.val_rms, v_rms), (rep.val_max_abs, v_mx), (rep.val_rel_rms, v_rel)]:
        assert got == pytest.approx(ref, rel=1e-6)
    np.testing.assert_allclose(rep.val_element_rms, np.sqrt(np.mean(v_err ** 2, axis=0)),
                               rtol=1e-6)
    phi = np.exp(-((samples[:, None, :] - fam.centres[None]) ** 2).sum(axis=-1) / 10.0)
    gram = phi.T @ phi                              # the Gaussian formula, all nodes at once
    assert rep.ridge == pytest.approx(1e-8 * np.trace(gram) / fam.n_nodes, rel=1e-12)
    sv = np.linalg.eigvalsh(gram)[::-1]
    assert rep.gram_condition > 1e12  # variance 10: the Gram is numerically singular
    sv_reg = sv + rep.ridge
    assert rep.regularised_condition == pytest.approx(sv_reg[0] / sv_reg[-1], rel=1e-3)


def test_fit_default_validation_is_independent_and_in_sample_box():
    fam = RBFFamily.from_box(LO6, HI6, 100, 3, layout="sobol", seed=1)
    seen = []

    def target(z):
        seen.append(z.copy())
        return np.cos(z[:, :3]) * np.sin(z[:, 3:])

    samples = box_samples(LO6, HI6, 400, seed=2)
    _, rep = fit_weights(fam, target, samples)
    assert rep.n_validation == 400 and len(seen) == 2
    train, val = seen
    np.testing.assert_array_equal(train, samples)
    assert np.all(val >= samples.min(axis=0)) and np.all(val <= samples.max(axis=0))
    assert not np.any(np.all(np.isclose(val[:, None, :], train[None, :, :]), axis=-1))
    assert rep.val_rel_rms < 0.05


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_inputs_raise(bad):
    fam = RBFFamily.from_box(LO3, HI3, 27, (3, 3))
    z = np.array([0.1, bad, 0.0])
    with pytest.raises(RBFInputError):
        fam.activations(z)
    with pytest.raises(RBFInputError):
        fam.activations(np.array([[0.0, 1.0, 0.0], [0.0, bad, 0.0]]))
    xi = fam.activations(np.array([0.0, 1.0, 0.0]))
    w = fam.zeros()
    w[1, 2, 5] = bad
    with pytest.raises(RBFInputError):
        fam.evaluate(w, xi)
    with pytest.raises(RBFInputError):
        fam.update_direction(xi, [1.0, bad, 0.0], [1.0, 2.0, 3.0])
    with pytest.raises(RBFInputError):
        fam.update_direction(xi, [1.0, 0.0, 0.0], [bad, 2.0, 3.0])
    with pytest.raises(RBFInputError):
        fit_weights(fam, lambda s: np.full((len(s), 3, 3), bad), box_samples(LO3, HI3, 64))
    with pytest.raises(RBFInputError):
        grid_centres([0.0, bad], [1.0, 1.0], 9)


def test_wrong_shapes_and_settings_raise():
    fam = RBFFamily.from_box(LO3, HI3, 27, (3, 3))
    gfam = RBFFamily(fam.centres, 3)
    xi = fam.activations(np.zeros(3))
    cases = [lambda: fam.activations(np.zeros(6)), lambda: fam.activations(np.zeros((2, 4))),
             lambda: fam.activations("abc"), lambda: fam.evaluate(np.zeros((3, 3, 26)), xi),
             lambda: fam.evaluate(fam.zeros(), xi[:-1]),
             lambda: fam.update_direction(xi, np.ones(3)),
             lambda: fam.update_direction(xi, np.ones(2), np.ones(3)),
             lambda: gfam.update_direction(xi, np.ones(3), np.ones(3)),
             lambda: gfam.update_direction(xi[:5], np.ones(3)),
             lambda: fit_weights(fam, lambda s: np.zeros((len(s), 3)), np.zeros((10, 3))),
             lambda: fit_weights(fam, cos_target, np.zeros((10, 6))),
             lambda: fit_weights(fam, cos_target, box_samples(LO3, HI3, 16), ridge=-1.0),
             lambda: RBFFamily(fam.centres, (3, 3), variance=0.0),
             lambda: RBFFamily(fam.centres, (3, 3), variance=np.nan),
             lambda: RBFFamily(fam.centres, (3, 3), convention="sigma"),
             lambda: RBFFamily(fam.centres, (3, 3, 3)),
             lambda: RBFFamily(np.zeros(5), 3),
             lambda: centres("random", LO3, HI3, 10), lambda: grid_centres(HI3, LO3, 10),
             lambda: grid_centres(LO3, HI3, 0), lambda: grid_centres(LO3, HI3, [2, 2]),
             lambda: qmc_centres(LO3, HI3, 10, method="latin")]
    for i, case in enumerate(cases):
        with pytest.raises(RBFInputError):
            case()
    assert issubclass(RBFInputError, ValueError)

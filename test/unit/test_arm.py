"""Planar arm kinematics and dynamics: Jacobians against finite differences, IK round trips,
the paper's P model against the physical model, Christoffel Coriolis against NOTES.md."""
import numpy as np
import pytest

from coord_sim.arm import (PAPER_P, Link, PaperArm, PhysicalArm, christoffel_coriolis,
                           paper_parameters)
from coord_sim.errors import InvalidInputError, UnreachablePoseError

RNG = np.random.default_rng(7)
LINKS = [Link(2.0, 1.0, 0.45, 0.17), Link(1.5, 0.8, 0.35, 0.09), Link(0.6, 0.25, 0.12, 0.004)]


def arms():
    return [PaperArm(PAPER_P, (1.0, 1.0, 0.2), (-1.3, 0.2), elbow=-1),
            PhysicalArm(LINKS, (0.4, -0.1), elbow=1),
            PhysicalArm(LINKS + [Link(0.3, 0.15, 0.07, 0.001)], (0.0, 0.0))]


def numeric_jacobian(f, x, h=1e-6):
    return np.column_stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(len(x))])


@pytest.mark.parametrize("arm", arms(), ids=["paper", "physical3", "physical4"])
def test_jacobians_match_finite_differences(arm):
    for _ in range(5):
        q, dq = RNG.uniform(-np.pi, np.pi, arm.n), RNG.normal(size=arm.n)
        np.testing.assert_allclose(arm.jacobian(q), numeric_jacobian(arm.forward_kinematics, q),
                                   atol=1e-8)
        h = 1e-6
        dJ = (arm.jacobian(q + h * dq) - arm.jacobian(q - h * dq)) / (2 * h)
        np.testing.assert_allclose(arm.jacobian_dot(q, dq), dJ, atol=1e-8)


@pytest.mark.parametrize("arm", arms(), ids=["paper", "physical3", "physical4"])
def test_inertia_derivative_gravity_and_coriolis_are_consistent(arm):
    for _ in range(5):
        q, dq = RNG.uniform(-np.pi, np.pi, arm.n), RNG.normal(size=arm.n)
        D = arm.inertia_matrix(q)
        np.testing.assert_allclose(D, D.T, atol=1e-14)
        assert np.linalg.eigvalsh(D).min() > 0
        dD_num = numeric_jacobian(lambda x: arm.inertia_matrix(x).ravel(), q)
        np.testing.assert_allclose(arm.inertia_derivative(q),
                                   dD_num.T.reshape(arm.n, arm.n, arm.n), atol=1e-8)
        np.testing.assert_allclose(arm.gravity_vector(q),
                                   numeric_jacobian(lambda x: np.atleast_1d(
                                       arm.potential_energy(x)), q)[0], atol=1e-7)
        # D' - 2C skew-symmetric, with D' = sum_i dD/dq_i dq_i
        N = np.tensordot(dq, arm.inertia_derivative(q), 1) - 2 * arm.coriolis_matrix(q, dq)
        np.testing.assert_allclose(N, -N.T, atol=1e-12)


def test_christoffel_matrix_equals_notes_and_printed_differs_in_c12_only():
    arm = PaperArm(PAPER_P)
    printed = PaperArm(PAPER_P, coriolis="printed")
    p2, p3, p4 = PAPER_P[1:4]
    for _ in range(5):
        q, dq = RNG.uniform(-np.pi, np.pi, 3), RNG.normal(size=3)
        C, Cp = arm.coriolis_matrix(q, dq), printed.coriolis_matrix(q, dq)
        c12 = (-p2 * (dq[0] + dq[1]) * np.sin(q[1]) - p3 * dq[2] * np.sin(q[2])
               - p4 * dq.sum() * np.sin(q[1] + q[2]))
        assert C[0, 1] == pytest.approx(c12, abs=1e-12)
        diff = Cp - C
        assert diff[0, 1] == pytest.approx(p2 * (dq[0] - dq[2]) * np.sin(q[1]), abs=1e-12)
        diff[0, 1] = 0.0
        np.testing.assert_allclose(diff, 0.0, atol=1e-12)


def test_printed_coriolis_breaks_skew_symmetry():
    arm = PaperArm(PAPER_P, coriolis="printed")
    q, dq = np.array([0.3, 1.0, -0.7]), np.array([0.5, -1.0, 0.8])
    N = np.tensordot(dq, arm.inertia_derivative(q), 1) - 2 * arm.coriolis_matrix(q, dq)
    assert np.abs(N + N.T).max() > 0.1


def test_physical_links_map_to_paper_model():
    for gravity in (9.81, 3.0):
        phys = PhysicalArm(LINKS, elbow=-1, gravity=gravity)
        paper = PaperArm(paper_parameters(LINKS, 9.81), [k.length for k in LINKS], elbow=-1,
                         gravity=gravity)
        for _ in range(5):
            q, dq = RNG.uniform(-np.pi, np.pi, 3), RNG.normal(size=3)
            np.testing.assert_allclose(phys.inertia_matrix(q), paper.inertia_matrix(q), atol=1e-12)
            np.testing.assert_allclose(phys.coriolis_matrix(q, dq), paper.coriolis_matrix(q, dq),
                                       atol=1e-12)
            np.testing.assert_allclose(phys.gravity_vector(q), paper.gravity_vector(q), atol=1e-12)


def test_christoffel_coriolis_of_a_known_two_link_arm():
    # two-link arm, point masses 1 kg at the tips, l = 1: C = h [[-q2', -(q1'+q2')], [q1', 0]]
    # with h = m2 l1 lc2 sin q2 (Spong, Hutchinson, Vidyasagar, eq 7.86).
    arm = PhysicalArm([Link(1.0, 1.0, 1.0, 0.0), Link(1.0, 1.0, 1.0, 0.0)])
    q, dq = np.array([0.2, 0.9]), np.array([0.7, -0.4])
    h = np.sin(q[1])
    np.testing.assert_allclose(arm.coriolis_matrix(q, dq),
                               -h * np.array([[dq[1], dq[0] + dq[1]], [-dq[0], 0.0]]), atol=1e-14)
    np.testing.assert_allclose(christoffel_coriolis(arm.inertia_derivative(q), dq),
                               arm.coriolis_matrix(q, dq))


@pytest.mark.parametrize("elbow", [1, -1])
def test_inverse_kinematics_round_trip_and_branch(elbow):
    arm = PaperArm(PAPER_P, (1.0, 0.8, 0.2), (0.3, -0.2), elbow=elbow)
    for _ in range(20):
        q = RNG.uniform(-np.pi, np.pi, 3)
        q[1] = elbow * RNG.uniform(0.1, 3.0)
        pose = arm.forward_kinematics(q)
        q_ik = arm.inverse_kinematics(pose)
        assert np.sign(q_ik[1]) == elbow
        np.testing.assert_allclose(np.angle(np.exp(1j * (q_ik - q))), 0.0, atol=1e-9)
        fk = arm.forward_kinematics(q_ik)
        np.testing.assert_allclose(fk[:2], pose[:2], atol=1e-12)
        assert np.angle(np.exp(1j * (fk[2] - pose[2]))) == pytest.approx(0.0, abs=1e-12)


def test_bad_input_raises_package_errors():
    arm = PaperArm(PAPER_P)
    with pytest.raises(UnreachablePoseError, match="out of reach"):
        arm.inverse_kinematics([3.0, 0.0, 0.0])
    with pytest.raises(InvalidInputError, match="shape"):
        arm.jacobian([0.1, 0.2])
    with pytest.raises(InvalidInputError, match="non-finite"):
        arm.inertia_matrix([0.1, np.nan, 0.2])
    with pytest.raises(InvalidInputError):
        PaperArm(PAPER_P, elbow=0)
    with pytest.raises(InvalidInputError):
        PhysicalArm([Link(-1.0, 1.0, 0.5, 0.1)] * 3)
    with pytest.raises(InvalidInputError):
        PaperArm(PAPER_P, coriolis="made-up")

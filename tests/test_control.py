"""The decoupled law against independent computations: the QP, the SVD pseudo-inverse, scipy's
Lyapunov solver, and the invariants the mathematics guarantees (docs/design.md sec. 2-5)."""

import zlib

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

import groupplan as gp
from groupplan.verify import moment_preserving_move
from conftest import random_configuration, rel

CASES = [
    pytest.param("covariance", 2, id="covariance-2d"),
    pytest.param("covariance", 3, id="covariance-3d"),
    pytest.param("variance", 2, id="variance-2d"),
    pytest.param("variance", 3, id="variance-3d"),
]
#: The same, with the 3-D sweeps in the slow set (they repeat the 2-D ones with bigger systems).
SWEEP_CASES = [pytest.param(*c.values, id=c.id, marks=[pytest.mark.slow] if c.id.endswith("3d") else [])
               for c in CASES]


def _configurations(abstraction, d, count, seed):
    """``count`` random configurations, N log-uniform in [d + 1, 10^4], a third strongly correlated."""
    rng = np.random.default_rng(seed)
    sizes = np.unique(np.round(np.logspace(np.log10(d + 1), 4, count)).astype(int))
    sizes = np.concatenate([[d + 1, 10_000], rng.choice(sizes, count - 2)])
    for k, n in enumerate(sizes):
        corr = [None, 0.95, -0.99][k % 3]
        corr = None if (corr is not None and d == 3 and corr < 0) else corr
        q = random_configuration(rng, int(n), d, correlation=corr)
        g_dot = rng.normal(size=gp.vector_size(d, abstraction)) * np.r_[np.ones(d), rng.uniform(0.1, 5, gp.vector_size(d, abstraction) - d)]
        yield q, g_dot


@pytest.mark.parametrize("abstraction, d", SWEEP_CASES)
def test_closed_form_matches_qp_and_pseudo_inverse(abstraction, d):
    """55 configurations per case (220 in all): closed form vs QP (OSQP, polished) <= 1e-8,
    vs the SVD minimum-norm solution of dphi u = g_dot <= 1e-12 (both relative 2-norm).

    1e-12: both sides are backward-stable computations; the measured worst is 4.4e-13 (d = 3,
    correlated clouds, mostly the SVD's own rounding). 1e-8: OSQP's tolerance is set to 1e-10 and
    the solution polished; measured worst 4.4e-13."""
    worst_qp = worst_pinv = 0.0
    sizes = []
    s2_seen = 0.0
    for q, g_dot in _configurations(abstraction, d, 55, seed=zlib.crc32(f"{abstraction}{d}".encode())):
        u = gp.decoupled_velocity(q, g_dot, abstraction)
        J = gp.jacobian(q, abstraction)
        u_pinv = np.linalg.lstsq(J, g_dot, rcond=None)[0].reshape(q.shape)
        worst_pinv = max(worst_pinv, rel(u, u_pinv))
        if q.shape[0] <= 10_000:
            worst_qp = max(worst_qp, rel(u, gp.qp_velocity(q, g_dot, abstraction)))
        gs = gp.group_state(q, abstraction)
        s2_seen = max(s2_seen, abs(gs.Sigma[0, 1]) / np.sqrt(gs.Sigma[0, 0] * gs.Sigma[1, 1]))
        sizes.append(q.shape[0])
    assert min(sizes) == d + 1 and max(sizes) == 10_000
    assert s2_seen > 0.9, "the corpus must contain strongly correlated configurations"
    assert worst_pinv <= 1e-12
    assert worst_qp <= 1e-8


def test_clarabel_agrees_with_closed_form():
    rng = np.random.default_rng(7)
    q = random_configuration(rng, 50, 2, correlation=0.97)
    g_dot = rng.normal(size=5)
    u = gp.decoupled_velocity(q, g_dot)
    assert rel(u, gp.qp_velocity(q, g_dot, solver="CLARABEL")) <= 1e-8


def test_printed_eq18_fails_the_qp_and_corrected_passes():
    """The paper's eq. (18) misses a factor 2: with sigma2 != 0 and sigma3_dot != 0 the printed
    law does not even satisfy dphi u = g_dot. The corrected one matches the QP."""
    rng = np.random.default_rng(3)
    q = random_configuration(rng, 30, 2, correlation=0.8)
    gs = gp.group_state(q)
    g_dot = np.array([0.3, -0.2, 0.0, 0.0, 1.0])  # only sigma3 changes
    u_qp = gp.qp_velocity(q, g_dot)
    dev = q - gs.mu
    A_printed = gp.paper_gain_2d(gs.Sigma, g_dot[2:], printed=True)
    u_printed = g_dot[:2] + dev @ A_printed
    u_fixed = gp.decoupled_velocity(q, g_dot, method="closed_form")
    assert rel(u_printed, u_qp) > 1e-2
    assert rel(gp.group_velocity(q, u_printed), g_dot) > 1e-2
    assert rel(u_fixed, u_qp) <= 1e-8


@pytest.mark.parametrize("corr", [0.0, 0.9, -0.999])
def test_closed_form_gain_equals_scipy_lyapunov(corr):
    """Eq. (13) (corrected) vs scipy's Bartels-Stewart solve of A Sigma + Sigma A = Sigma_dot."""
    rng = np.random.default_rng(11)
    q = random_configuration(rng, 40, 2, correlation=corr)
    Sigma = gp.group_state(q).Sigma
    sd = rng.normal(size=3)
    Sd = np.array([[sd[0], sd[1]], [sd[1], sd[2]]])
    A_ref = scipy.linalg.solve_continuous_lyapunov(Sigma, Sd)
    assert rel(gp.paper_gain_2d(Sigma, sd), A_ref) <= 1e-12
    assert rel(gp.lyapunov_gain(Sigma, Sd), A_ref) <= 1e-12


def _per_robot_reference(q_i, g, g_dot, abstraction, d):
    """Robot i's velocity from (q_i, g, g_dot) alone, by an independent route: Sigma_dot from g_dot,
    then A from the Lyapunov equation as a d^2 x d^2 linear system (Kronecker products), or
    eq. (34) written out for the variance abstraction."""
    mu = g[:d]
    if abstraction == "variance":
        return g_dot[:d] + g_dot[d] / (2 * g[d]) * (q_i - mu)
    iu = np.triu_indices(d)
    S, Sd = np.zeros((d, d)), np.zeros((d, d))
    S[iu], Sd[iu] = g[d:], g_dot[d:]
    S, Sd = S + np.triu(S, 1).T, Sd + np.triu(Sd, 1).T
    A = np.linalg.solve(np.kron(np.eye(d), S) + np.kron(S, np.eye(d)), Sd.ravel()).reshape(d, d)
    return g_dot[:d] + A @ (q_i - mu)


@pytest.mark.parametrize("abstraction, d", CASES)
def test_decoupling(abstraction, d):
    """Moving the other robots without changing g leaves robot i's velocity unchanged, and each
    robot's law from (q_i, g, g_dot) alone equals an independent per-robot formula (a Kronecker
    solve of the Lyapunov equation, not the package's eq. 13 or eigenbasis solver) to 1e-12."""
    rng = np.random.default_rng(5)
    q = random_configuration(rng, 12, d)
    g_dot = rng.normal(size=gp.vector_size(d, abstraction))
    i = 0
    q2 = moment_preserving_move(q, np.arange(1, 12), rng)
    g, g2 = gp.group_state(q, abstraction).vector, gp.group_state(q2, abstraction).vector
    assert np.allclose(g, g2, rtol=1e-12, atol=1e-12)
    assert np.linalg.norm(q2[1:] - q[1:]) > 1.0  # the others really moved
    u, u2 = gp.decoupled_velocity(q, g_dot, abstraction), gp.decoupled_velocity(q2, g_dot, abstraction)
    assert np.allclose(u[i], u2[i], rtol=1e-10, atol=1e-12)
    assert np.linalg.norm(u2[1:] - u[1:]) > 1e-3
    for j in range(12):
        ref = _per_robot_reference(q[j], g, g_dot, abstraction, d)
        assert np.allclose(gp.robot_velocity(q[j], g, g_dot, abstraction), ref, rtol=1e-12, atol=1e-12)
        assert np.allclose(u[j], ref, rtol=1e-11, atol=1e-11)


def test_moment_preserving_move_is_linear_time():
    """The decoupling check's move keeps g (to rounding) at N = 10^5 without an N x N matrix."""
    rng = np.random.default_rng(0)
    q = random_configuration(rng, 100_000, 2)
    moved = moment_preserving_move(q, np.arange(1, q.shape[0]), rng)
    assert np.allclose(gp.group_state(moved).vector, gp.group_state(q).vector, rtol=1e-10, atol=1e-9)
    assert np.abs(moved[1:] - q[1:]).max() > 1e-3


@pytest.mark.parametrize("abstraction, d", CASES)
def test_energy_identity(abstraction, d):
    """sum |u_i|^2 = robot_energy(g, g_dot) = g_dot^T (dphi dphi^T)^{-1} g_dot (docs/design.md sec. 3)."""
    rng = np.random.default_rng(17)
    for n in (d + 1, 25, 3000):
        q = random_configuration(rng, n, d, correlation=0.9)
        gs = gp.group_state(q, abstraction)
        g_dot = rng.normal(size=gs.vector.size)
        J = gp.jacobian(q, abstraction)
        quad = g_dot @ np.linalg.solve(J @ J.T, g_dot)
        u = gp.decoupled_velocity(q, g_dot, abstraction)
        assert gp.robot_energy(gs, g_dot) == pytest.approx(np.sum(u**2), rel=1e-12)
        assert gp.robot_energy(gs, g_dot) == pytest.approx(quad, rel=1e-10)


def _rotating_ellipse(t):
    """Smooth SPD reference Sigma(t) = R(t) diag(a, b) R(t)^T and mu(t), with derivatives."""
    th, a, b = 0.8 * t, 2.0 + np.sin(t), 0.5 + 0.2 * t
    dth, da, db = 0.8, np.cos(t), 0.2
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    dR = dth * np.array([[-np.sin(th), -np.cos(th)], [np.cos(th), -np.sin(th)]])
    D, dD = np.diag([a, b]), np.diag([da, db])
    S = R @ D @ R.T
    dS = dR @ D @ R.T + R @ dD @ R.T + R @ D @ dR.T
    mu_dot = np.array([1.0, 0.5 * np.cos(t)])
    return S, dS, mu_dot


def _integrate(q0, rhs, t_end):
    sol = solve_ivp(lambda t, y: rhs(t, y.reshape(q0.shape)).ravel(), (0, t_end), q0.ravel(),
                    method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)
    assert sol.success
    return [sol.sol(t).reshape(q0.shape) for t in np.linspace(0, t_end, 21)]


def test_proposition4_shape_and_orientation_preserved(paper_q0):
    """Eq. (34): l_ij(t) = l_ij(0) sqrt(sigma(t)/sigma(0)) and the directions of q_i - q_j are
    constant (Proposition 4), to 1e-9 along a trajectory integrated by scipy's DOP853 (tol 1e-12)."""
    def rhs(t, q):
        g_dot = np.array([np.cos(t), -1.0, -2.0 * np.sin(2 * t)])
        return gp.decoupled_velocity(q, g_dot, "variance")

    traj = _integrate(paper_q0, rhs, 2.0)
    iu = np.triu_indices(10, 1)
    def pair_vectors(q):
        return (q[:, None, :] - q[None, :, :])[iu]
    v0 = pair_vectors(traj[0])
    l0 = np.linalg.norm(v0, axis=1)
    s0 = gp.group_state(traj[0], "variance").sigma
    for q in traj[1:]:
        v = pair_vectors(q)
        l = np.linalg.norm(v, axis=1)
        s = gp.group_state(q, "variance").sigma
        assert np.max(np.abs(l - l0 * np.sqrt(s / s0))) <= 1e-9
        assert np.max(np.abs(v / l[:, None] - v0 / l0[:, None])) <= 1e-9
    assert abs(s - s0) > 1.0  # the scale really changed


def test_mahalanobis_invariance_under_eq13(paper_q0):
    """Under eq. (13) the robots move by an affine map, so m_i = d_i^T Sigma^{-1} d_i is constant
    (docs/design.md sec. 5); to 1e-9 along a rotating, stretching ellipse integrated by DOP853."""
    mu0 = paper_q0.mean(0)
    gs0 = gp.group_state(paper_q0)
    S_ref0 = _rotating_ellipse(0.0)[0]
    # start the robots on the reference ellipse: whiten, then colour with S_ref(0)
    L0, Lr = np.linalg.cholesky(gs0.Sigma), np.linalg.cholesky(S_ref0)
    q0 = mu0 + (paper_q0 - mu0) @ np.linalg.inv(L0).T @ Lr.T

    def rhs(t, q):
        _, dS, mu_dot = _rotating_ellipse(t)
        return gp.decoupled_velocity(q, np.r_[mu_dot, dS[0, 0], dS[0, 1], dS[1, 1]])

    traj = _integrate(q0, rhs, 3.0)
    m0 = gp.mahalanobis(q0, q0.mean(0), gp.group_state(q0).Sigma)
    for k, q in enumerate(traj[1:], start=1):
        gs = gp.group_state(q)
        assert np.max(np.abs(gp.mahalanobis(q, gs.mu, gs.Sigma) - m0)) <= 1e-9
        # open-loop g_dot is realised exactly: Sigma follows the reference
        assert np.allclose(gs.Sigma, _rotating_ellipse(3.0 * k / 20)[0], atol=1e-9)
    # and the shape really changed (so the invariance is not trivial)
    assert abs(gs.Sigma[0, 1] - gs0.Sigma[0, 1]) > 0.1


def test_realised_group_velocity_is_the_command():
    rng = np.random.default_rng(23)
    q = random_configuration(rng, 200, 3, correlation=0.7)
    g_dot = rng.normal(size=9)
    u = gp.decoupled_velocity(q, g_dot, method="lyapunov")
    J = gp.jacobian(q)
    assert rel(gp.group_velocity(q, u), g_dot) <= 1e-12
    assert rel(J @ u.ravel(), g_dot) <= 1e-12


@pytest.mark.parametrize("abstraction", ["covariance", "variance"])
@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e4])
def test_the_qp_reference_is_unit_free(abstraction, scale, paper_q0):
    """The paper's robots in micrometres, metres and tens of kilometres, g_dot of matching units
    (a length per second for the mean, a length squared for the spread): the QP (OSQP, Clarabel)
    equals the closed form to 1e-12 relative at every scale. At 1e-6 OSQP called the QP
    infeasible (rows of order 1e-6), and verify then exited 3, "no plan", after a plan."""
    rng = np.random.default_rng(5)
    q = paper_q0 * scale
    n = 5 if abstraction == "covariance" else 3
    g_dot = rng.normal(size=n) * np.r_[scale, scale, [scale**2] * (n - 2)]
    u = gp.decoupled_velocity(q, g_dot, abstraction)
    for solver in ("OSQP", "CLARABEL"):
        u_qp = gp.qp_velocity(q, g_dot, abstraction, solver=solver)
        assert np.linalg.norm(u_qp - u) <= 1e-12 * np.linalg.norm(u)

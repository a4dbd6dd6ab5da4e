"""Group state, dphi, containment bounds and input errors (paper sec. 3.1, 4; docs/design.md sec. 1, 5)."""

import numpy as np
import pytest

import groupplan as gp
from conftest import random_configuration


def test_paper_initial_group_state(paper_q0):
    """Sec. 4.1: mu(0) = (5.1, 5.7), sigma(0) = 7.3 (printed to 2 digits; exact here)."""
    gs = gp.group_state(paper_q0, "variance")
    assert np.allclose(gs.mu, [5.1, 5.7], atol=1e-12)
    assert gs.sigma == pytest.approx(7.3, abs=1e-12)
    assert gs.n_robots == 10
    assert np.allclose(gs.vector, [5.1, 5.7, 7.3])
    cov = gp.group_state(paper_q0, "covariance")
    assert np.allclose(cov.Sigma, np.cov(paper_q0.T, bias=True), atol=1e-12)
    assert np.allclose(cov.vector, [5.1, 5.7, cov.Sigma[0, 0], cov.Sigma[0, 1], cov.Sigma[1, 1]])


def test_paper_invariant_bounds(paper_q0):
    """docs/design.md sec. 5: rho* for the paper's robots, computed here by an independent route.

    Circle (eq. 34): the farthest robot from mu = (5.1, 5.7) is (9, 6), |d|^2 = 3.9^2 + 0.3^2 =
    15.3, and sigma = 7.3, so rho* = 15.3 / 7.3 = 2.0959. Ellipse: max_i d_i^T Sigma^{-1} d_i with
    Sigma^{-1} from the explicit 2 x 2 inverse (not the package's formula) is 4.65."""
    assert gp.containment_rho(paper_q0, "variance", "invariant") == pytest.approx(15.3 / 7.3, rel=1e-12)
    d = paper_q0 - paper_q0.mean(axis=0)
    S = d.T @ d / len(d)
    inv = np.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / (S[0, 0] * S[1, 1] - S[0, 1] ** 2)
    expected = max(float(v @ inv @ v) for v in d)
    assert gp.containment_rho(paper_q0, "covariance", "invariant") == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(4.65, abs=0.005)


def test_samuelson_bound_is_tight():
    """One outlier and N-1 coincident robots reach |d|^2 = (N-1) sigma (docs/design.md sec. 5)."""
    n = 7
    q = np.zeros((n, 2))
    q[0] = [3.0, 0.0]
    q[1:, 1] = np.linspace(-1e-3, 1e-3, n - 1)  # tiny spread: non-degenerate
    rho = gp.containment_rho(q, "variance", "invariant")
    assert rho == pytest.approx(n - 1, rel=1e-6)
    assert rho <= n - 1


@pytest.mark.parametrize("d", [2, 3])
def test_bounds_hold_for_random_clouds(d):
    """worst_case (N - 1) and paper (N) hold for any cloud (Samuelson), and the invariant rho* of a
    start still holds after any affine motion q -> mu' + M (q - mu), the decoupled law's motions
    (docs/design.md sec. 5): the normalised spread is unchanged to rounding (1e-9 relative)."""
    rng = np.random.default_rng(2)
    for n in (d + 1, 10, 500):
        q = random_configuration(rng, n, d, correlation=0.9)
        for ab in ("covariance", "variance"):
            inv = gp.containment_rho(q, ab, "invariant")
            assert inv <= gp.containment_rho(q, ab, "worst_case") * (1 + 1e-12) <= n
            assert gp.containment_margin(q, n - 1.0, ab) >= -1e-12
            M = rng.normal(size=(d, d)) + 2 * np.eye(d) if ab == "covariance" else rng.uniform(0.2, 3) * np.eye(d)
            moved = rng.normal(size=d) + (q - q.mean(axis=0)) @ M.T
            assert gp.containment_margin(moved, inv, ab) == pytest.approx(0.0, abs=1e-9)
            assert gp.containment_margin(moved, inv * 0.99, ab) < 0  # rho* is tight: a smaller set fails


def test_jacobian_matches_finite_differences():
    """eq. (12) against central differences of phi (step 1e-6, error O(h^2) ~ 1e-12)."""
    rng = np.random.default_rng(4)
    for d, ab in [(2, "covariance"), (3, "covariance"), (2, "variance"), (3, "variance")]:
        q = random_configuration(rng, 6, d)
        J = gp.jacobian(q, ab)
        h = 1e-6
        fd = np.empty_like(J)
        for c in range(q.size):
            e = np.zeros(q.size)
            e[c] = h
            fd[:, c] = (gp.group_state(q + e.reshape(q.shape), ab).vector
                        - gp.group_state(q - e.reshape(q.shape), ab).vector) / (2 * h)
        assert np.allclose(J, fd, atol=1e-8)


def test_det_dphi_dphiT_formula():
    """Proof of Proposition 1: det(dphi dphi^T) = (16/N^5)(s1 + s3)(s1 s3 - s2^2)."""
    rng = np.random.default_rng(8)
    for n in (3, 9, 40):
        q = random_configuration(rng, n, 2)
        J = gp.jacobian(q)
        s1, s2, s3 = gp.group_state(q).vector[2:]
        assert np.linalg.det(J @ J.T) == pytest.approx(16 / n**5 * (s1 + s3) * (s1 * s3 - s2**2), rel=1e-10)


def test_pack_unpack_round_trip():
    rng = np.random.default_rng(1)
    q = random_configuration(rng, 20, 3)
    gs = gp.group_state(q)
    mu, Sigma = gp.unpack(gs.vector, 3, "covariance")
    assert np.array_equal(mu, gs.mu) and np.allclose(Sigma, gs.Sigma, rtol=0, atol=0)
    assert gp.vector_size(3, "covariance") == 9 and gp.vector_size(2, "variance") == 3


BAD_POSITIONS = [
    pytest.param(np.zeros((2, 2)), gp.InputError, "N >= 3", id="too-few-2d"),
    pytest.param(np.eye(3), gp.InputError, "N >= 4", id="too-few-3d"),
    pytest.param(np.zeros(6), gp.InputError, "shape (N, 2) or (N, 3)", id="1-d"),
    pytest.param(np.zeros((5, 4)), gp.InputError, "got (5, 4)", id="d=4"),
    pytest.param([[0, 0], [1, np.nan], [2, 1]], gp.InputError, "finite", id="nan"),
    pytest.param([[0, 0], [1, np.inf], [2, 1]], gp.InputError, "finite", id="inf"),
    pytest.param([["a", "b"]] * 3, gp.InputError, "numeric", id="strings"),
    pytest.param([[0, 0], [1, 1], [2, 2], [3, 3]], gp.DegenerateConfigurationError,
                 "lambda_min(Sigma)/trace(Sigma)", id="collinear"),
    pytest.param(np.ones((4, 2)), gp.DegenerateConfigurationError, "coincident", id="coincident"),
]


@pytest.mark.parametrize("q, error, text", BAD_POSITIONS)
def test_bad_positions_raise(q, error, text):
    with pytest.raises(error) as info:
        gp.group_state(q, "covariance")
    assert text in str(info.value)
    assert isinstance(info.value, ValueError)
    assert str(info.value).startswith("q")  # names the argument


def test_variance_abstraction_accepts_collinear_rejects_coincident():
    """The variance map is a submersion unless all robots coincide: collinear is fine."""
    line = [[0, 0], [1, 1], [2, 2], [3, 3]]
    assert gp.group_state(line, "variance").sigma == pytest.approx(2.5)
    with pytest.raises(gp.DegenerateConfigurationError, match=r"coincident.*sqrt\(sigma\) = 0"):
        gp.group_state(np.ones((4, 2)), "variance")
    # relative to the robots' distance from the origin: a spread of 10 at 5e6 is a spread
    far = np.random.default_rng(0).normal(size=(50, 2)) * 10 + 5e6
    assert gp.group_state(far, "variance").sigma == pytest.approx(np.var(far, axis=0).sum(), rel=1e-9)


def test_bad_arguments_raise(paper_q0):
    with pytest.raises(gp.InputError, match="abstraction must be one of 'covariance', 'variance'; got 'varience'"):
        gp.group_state(paper_q0, "varience")
    with pytest.raises(gp.InputError, match=r"g_dot must have shape \(5,\); got \(3,\)"):
        gp.decoupled_velocity(paper_q0, [1, 2, 3], "covariance")
    with pytest.raises(gp.InputError, match="g_dot must be finite"):
        gp.decoupled_velocity(paper_q0, [1, 2, np.nan], "variance")
    with pytest.raises(gp.InputError, match="method must be one of"):
        gp.decoupled_velocity(paper_q0, np.zeros(5), method="fast")
    with pytest.raises(gp.InputError, match="d = 2 only; got d = 3"):
        gp.decoupled_velocity(np.random.default_rng(0).normal(size=(5, 3)), np.zeros(9), method="closed_form")
    with pytest.raises(gp.InputError, match="mode must be one of"):
        gp.containment_rho(paper_q0, "variance", "tight")
    with pytest.raises(gp.InputError, match="gs must be a GroupState"):
        gp.robot_energy(paper_q0, np.zeros(5))
    with pytest.raises(gp.InputError, match="g: sigma must be positive; got -1.0"):
        gp.robot_velocity([0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0], "variance")
    with pytest.raises(gp.InputError, match="solver must be one of"):
        gp.qp_velocity(paper_q0, np.zeros(5), solver="GUROBI")


def test_more_bad_arguments_raise(paper_q0):
    with pytest.raises(gp.InputError, match="g: Sigma must be positive definite"):
        gp.law_gain([0, 0, 1, 2, 1], np.zeros(5), 2, "covariance")
    with pytest.raises(gp.InputError, match="g: Sigma must be positive definite"):
        gp.decoupled_velocity(paper_q0, np.zeros(5), g=[0, 0, -1, 0, 1])
    with pytest.raises(gp.InputError, match="Sigma must be positive definite; its smallest eigenvalue is 0"):
        gp.paper_gain_2d(np.array([[1.0, 1.0], [1.0, 1.0]]), [1, 0, 0])
    with pytest.raises(gp.DegenerateConfigurationError):
        gp.containment_margin([[0, 0], [1, 1], [2, 2], [3, 3]], 3.0, "covariance")
    with pytest.raises(gp.InputError, match="n_robots must be a whole number"):
        gp.energy_rate([0, 0, 1], [1, 0, 0], -5, 2, "variance")
    with pytest.raises(gp.InputError, match="u must be finite"):
        gp.group_velocity(paper_q0, np.full((10, 2), np.nan))
    with pytest.raises(gp.InputError, match="d must be 2 or 3"):
        gp.FunctionReference(lambda t: 0, lambda t: 0, d=7, abstraction="variance")
    with pytest.raises(gp.InputError, match="faults.stuck must be a sequence"):
        gp.simulate(paper_q0, gp.Track(gp.PiecewiseConstantField([0, 1], [[5.1, 5.7, 7.3], [6, 6, 7]], d=2,
                                                                  abstraction="variance")), 1.0,
                    faults=gp.Faults(stuck=3))


def test_abstractions_are_objects_with_one_string_boundary():
    """Names are turned into objects once (as cvxpy maps solver names to classes); the objects own
    their sizes and mathematics, compare by value, and a mismatched d is refused."""
    cov, var = gp.as_abstraction("covariance", 3), gp.as_abstraction("variance", 2)
    assert cov == gp.Covariance(3) and var == gp.Variance(2) and cov != gp.Covariance(2)
    assert (cov.size, var.size, gp.Covariance(2).size) == (9, 3, 5)
    assert gp.as_abstraction(cov, 3) is cov
    with pytest.raises(gp.InputError, match="is for d = 3; the robots have d = 2"):
        gp.group_state(np.eye(3)[:, :2] + [[0, 0], [0, 1], [1, 1]], cov)
    with pytest.raises(gp.InputError, match="d must be 2 or 3"):
        gp.Covariance(4)
    # the variance spread is sigma = trace(Sigma): pack and unpack agree with the covariance one
    rng = np.random.default_rng(3)
    q = random_configuration(rng, 30, 2)
    gs = gp.group_state(q, "covariance")
    assert gp.group_state(q, var).vector[2] == pytest.approx(np.trace(gs.Sigma), rel=1e-14)
    assert np.allclose(gp.Covariance(2).pack_many(gs.mu[None], gs.Sigma[None])[0], gs.vector, rtol=0, atol=0)


def test_complex_and_boolean_positions_are_refused():
    with pytest.raises(gp.InputError, match="real"):
        gp.group_state(np.array([[0, 0], [1, 0], [0, 1j]]) + 0j)
    with pytest.raises(gp.InputError, match="numeric"):
        gp.group_state(np.array([[True, False], [False, True], [True, True]]))

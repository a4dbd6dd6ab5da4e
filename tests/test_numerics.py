"""The decoupled law in ill-conditioned groups: as accurate as least squares.

``groupplan.decoupled_velocity(q, g_dot)`` (no broadcast g: the moments come from q) promises
velocities "as accurate as a least-squares solve of the Jacobian equation" up to condition
numbers of Sigma of 1e10 (groupplan/abstraction/covariance.py). Checked here against

* numpy.linalg.lstsq on the package's own Jacobian (a backward-stable solver: the yardstick for
  what float64 can do with the same J), in a seeded hypothesis property test;
* the exact minimum-norm solution ``u* = J^T (J J^T)^{-1} g_dot`` in 80-digit mpmath, from the
  float positions taken as exact;
* the variance abstraction (always well conditioned) on collinear and far-away clouds.

Configurations are built with a prescribed condition number of Sigma: standard normal points
are whitened so that their sample covariance is exactly I (up to rounding), stretched by
(1, 1/sqrt(cond)), rotated, scaled and offset.
"""

import math

import mpmath
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import groupplan as gp
from groupplan.abstraction.covariance import REFINE_CONDITION
from groupplan.errors import DegenerateConfigurationError
from conftest import random_configuration, rel


def conditioned_cloud(rng, n, cond, scale=1.0, offset=0.0, angle=0.0):
    """n points in the plane whose sample covariance is scale^2 R diag(1, 1/cond) R^T."""
    z = rng.normal(size=(n, 2))
    z -= z.mean(axis=0)
    L = np.linalg.cholesky(z.T @ z / n)
    z = np.linalg.solve(L, z.T).T * np.array([1.0, 1.0 / math.sqrt(cond)])
    c, s = math.cos(angle), math.sin(angle)
    direction = rng.normal(size=2)
    direction /= np.linalg.norm(direction)
    return scale * (z @ np.array([[c, s], [-s, c]])) + offset * scale * direction


def state_scaled_g_dot(rng, q, kind):
    """g_dot with mu_dot ~ 1 and Sigma_dot ~ the entries of Sigma: either entrywise
    (Sigma_dot_jk = Sigma_jk X_jk, X symmetric standard normal: large in the thin direction)
    or tangent to a linear motion (Sigma_dot = B Sigma + Sigma B^T, B standard normal)."""
    Sigma = gp.group_state(q, check=False).Sigma
    if kind == "entrywise":
        X = rng.normal(size=(2, 2))
        Sigma_dot = Sigma * (X + X.T) / math.sqrt(2)
    else:
        B = rng.normal(size=(2, 2))
        Sigma_dot = B @ Sigma + Sigma @ B.T
    return gp.pack(rng.normal(size=2), Sigma_dot, "covariance")


def residual(J, u, g_dot):
    return float(np.linalg.norm(J @ u.ravel() - g_dot) / np.linalg.norm(g_dot))


# ----------------------------------------------------------------------------- hypothesis property
@settings(max_examples=400, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n_step=st.integers(0, 40),
    shape=st.sampled_from(["conditioned", "correlated"]),
    cond_decade=st.integers(0, 9),
    rho_decade=st.integers(1, 6),
    scale_decade=st.integers(-3, 2),
    offset_decade=st.integers(-3, 2),
    angle=st.floats(0.0, math.pi),
    kind=st.sampled_from(["entrywise", "tangent"]),
)
def test_law_is_as_accurate_as_lstsq(seed, n_step, shape, cond_decade, rho_decade, scale_decade, offset_decade, angle, kind):
    """Relative residual |J u - g_dot| / |g_dot| of the law, J = groupplan.jacobian(q), is at
    most max(1e-10, 10 x that of numpy.linalg.lstsq(J, g_dot)).

    N in 3..500; either a cloud of prescribed cond(Sigma) in 1..1e10 or random_configuration with
    correlation in 0.9..1 - 1e-6 (1 - rho log-uniform); scales 1e-3..1e3; offsets 1e-3..1e3 times
    the scale (hypothesis draws the decade of each, the seeded generator a log-uniform position in
    it, so that every decade is visited rather than hypothesis' favourite values). Configurations
    that group_state rejects as degenerate (lambda_min / trace <= 1e-10) are skipped.

    Tolerance: lstsq is backward stable, so its residual is the float64 floor for this J; a
    factor 10 allows for a different but equally stable order of operations, and 1e-10 is an
    absolute floor (1e6 eps) for when lstsq happens to be far below the rounding of the
    moments themselves."""
    rng = np.random.default_rng(seed)
    n = int(round(3 * (500 / 3) ** (n_step / 40)))  # 3 .. 500, geometrically
    # hypothesis picks the decades, the seeded generator the position within each (log-uniform)
    scale = 10.0 ** (scale_decade + rng.uniform())
    offset = 10.0 ** (offset_decade + rng.uniform())
    if shape == "conditioned":
        q = conditioned_cloud(rng, n, 10.0 ** (cond_decade + rng.uniform()), scale, offset, angle)
    else:
        q = random_configuration(rng, n, 2, correlation=1.0 - 10.0 ** -(rho_decade - rng.uniform()))
        q = (q - q.mean(axis=0)) * scale + offset * scale * rng.choice([-1.0, 1.0], size=2)
    try:
        gp.group_state(q, "covariance")
    except DegenerateConfigurationError:
        assume(False)
    g_dot = state_scaled_g_dot(rng, q, kind)
    u = gp.decoupled_velocity(q, g_dot, "covariance")
    J = gp.jacobian(q, "covariance")
    u_ls = np.linalg.lstsq(J, g_dot, rcond=None)[0]
    r_law, r_ls = residual(J, u, g_dot), residual(J, u_ls, g_dot)
    assert r_law <= max(1e-10, 10 * r_ls), f"law residual {r_law:.3g}, lstsq {r_ls:.3g}"


THRESHOLD_CASES = [
    pytest.param(0.9, 0.0, id="below-refine-threshold-at-origin"),
    pytest.param(0.9, 1e3, id="below-refine-threshold-offset1e3"),
    pytest.param(0.3, 1e3, id="cond3e3-offset1e3"),
    pytest.param(1.1, 1e3, id="above-refine-threshold-offset1e3"),
]


@pytest.mark.parametrize("cond_factor, offset", THRESHOLD_CASES)
def test_law_at_the_refinement_threshold(cond_factor, offset):
    """The law switches from the closed form to the refined solve at cond(Sigma) =
    REFINE_CONDITION = 1e4; probe both sides, at the origin and 1e3 spreads away from it
    (inside the range of the property test above), over 20 seeds each (N = 200, unit spread,
    entrywise Sigma_dot). Same criterion and tolerance as the property test: relative residual
    <= max(1e-10, 10 x lstsq's)."""
    cond = cond_factor * REFINE_CONDITION
    worst = []
    for seed in range(20):
        rng = np.random.default_rng(3000 + seed)
        q = conditioned_cloud(rng, 200, cond, 1.0, offset, rng.uniform(0, math.pi))
        g_dot = state_scaled_g_dot(rng, q, "entrywise")
        u = gp.decoupled_velocity(q, g_dot, "covariance")
        J = gp.jacobian(q, "covariance")
        u_ls = np.linalg.lstsq(J, g_dot, rcond=None)[0]
        r_law, r_ls = residual(J, u, g_dot), residual(J, u_ls, g_dot)
        if r_law > max(1e-10, 10 * r_ls):
            worst.append((seed, r_law, r_ls))
    assert not worst, "law residual above max(1e-10, 10 x lstsq) for (seed, law, lstsq): " + ", ".join(
        f"({k}, {a:.2g}, {b:.2g})" for k, a, b in worst)


# ----------------------------------------------------------------------------- 80-digit reference
def exact_min_norm(q, g_dot):
    """u* = J^T (J J^T)^{-1} g_dot in 80 digits, J = dphi(q) of the float q taken as exact:
    rows mu (1/N per robot and axis) and Sigma_jk ((delta_aj d_i^k + delta_ak d_i^j) / N),
    with the exact mean."""
    with mpmath.workdps(80):
        n, d = q.shape
        Q = [[mpmath.mpf(float(x)) for x in row] for row in q]
        mu = [mpmath.fsum(Q[i][a] for i in range(n)) / n for a in range(d)]
        D = [[Q[i][a] - mu[a] for a in range(d)] for i in range(n)]
        rows = []
        for a in range(d):
            r = [mpmath.mpf(0)] * (n * d)
            for i in range(n):
                r[i * d + a] = mpmath.mpf(1) / n
            rows.append(r)
        for j in range(d):
            for k in range(j, d):
                r = [mpmath.mpf(0)] * (n * d)
                for i in range(n):
                    r[i * d + j] += D[i][k] / n
                    r[i * d + k] += D[i][j] / n
                rows.append(r)
        J = mpmath.matrix(rows)
        u = J.T * mpmath.lu_solve(J * J.T, mpmath.matrix([mpmath.mpf(float(x)) for x in g_dot]))
        return np.array([float(x) for x in u])


def _reference_cases():
    rng = np.random.default_rng(2024)
    cases = []
    for k in range(30):
        cases.append(pytest.param(int(rng.integers(5, 61)), float(10 ** rng.uniform(6, 9.95)),
                                  float(10 ** rng.uniform(-2, 2)), float(10 ** rng.uniform(-2, 2)),
                                  ["entrywise", "tangent"][k % 2], 1000 + k, id=f"case{k:02d}"))
    return cases


@pytest.mark.parametrize("n, cond, scale, offset, kind, seed", _reference_cases())
def test_law_vs_80_digit_reference(n, cond, scale, offset, kind, seed):
    """30 seeded clouds, cond(Sigma) in 1e6..1e10, N in 5..60, scales and offsets 1e-2..1e2.
    Relative 2-norm error of the law against the exact minimum-norm solution is at most
    max(1e-9, 10 x lstsq's error against the same reference).

    Tolerance: lstsq's forward error is ~eps cond(J) ~ eps sqrt(cond(Sigma)) x (offset / spread),
    the float64 floor for a solver that forms J; 10x allows for a different stable order of
    operations; 1e-9 is an absolute floor (~eps x 1e7, i.e. eps sqrt(1e10) x 100)."""
    rng = np.random.default_rng(seed)
    q = conditioned_cloud(rng, n, cond, scale, offset, rng.uniform(0, math.pi))
    gs = gp.group_state(q, "covariance")  # not degenerate by construction
    lam = np.linalg.eigvalsh(gs.Sigma)
    assert 0.5 * cond <= lam[1] / lam[0] <= 2 * cond
    g_dot = state_scaled_g_dot(rng, q, kind)
    u = gp.decoupled_velocity(q, g_dot, "covariance").ravel()
    u_ls = np.linalg.lstsq(gp.jacobian(q, "covariance"), g_dot, rcond=None)[0]
    u_ref = exact_min_norm(q, g_dot)
    err, err_ls = rel(u, u_ref), rel(u_ls, u_ref)
    assert err <= max(1e-9, 10 * err_ls), f"law error {err:.3g}, lstsq {err_ls:.3g}"


def test_reference_is_the_minimum_norm_solution():
    """The mpmath reference itself: it solves J u = g_dot (residual <= 1e-14 in float, the
    rounding of evaluating J u) and is orthogonal to the null space of J (it lies in the row
    space: its projection off the row space, via an SVD of J, is <= 1e-12 of it), on a
    well-conditioned cloud where the float SVD is trustworthy."""
    rng = np.random.default_rng(7)
    q = conditioned_cloud(rng, 12, 4.0, 1.0, 0.5, 0.3)
    g_dot = state_scaled_g_dot(rng, q, "tangent")
    u = exact_min_norm(q, g_dot)
    J = gp.jacobian(q, "covariance")
    assert residual(J, u, g_dot) <= 1e-14
    _, _, Vt = np.linalg.svd(J)
    null = Vt[J.shape[0]:]
    assert np.linalg.norm(null @ u) <= 1e-12 * np.linalg.norm(u)


# ----------------------------------------------------------------------------- the variance abstraction
def _line_cloud(rng, n, noise, offset):
    x = rng.normal(size=n) * 3.0
    q = np.column_stack([x, 2.0 * x + 1.0]) + offset
    return q + noise * rng.normal(size=(n, 2))


@pytest.mark.parametrize("noise, offset", [
    pytest.param(0.0, 0.0, id="exactly-collinear"),
    pytest.param(1e-9, 0.0, id="near-collinear"),
    pytest.param(0.0, 50.0, id="collinear-offset"),
    pytest.param(1e-6, -30.0, id="near-collinear-offset"),
])
def test_variance_law_on_collinear_clouds(noise, offset):
    """Collinear robots are fine for the variance abstraction (only coincident ones are not),
    while the covariance abstraction rejects them (lambda_min / trace <= 1e-10).

    The law u = mu_dot + sigma_dot / (2 sigma) d_i vs lstsq on its Jacobian, relative 2-norm
    difference <= 1e-12: J J^T = diag(1/N, 1/N, 4 sigma / N) (the mean rows are orthogonal to
    the deviation row), so both solutions are accurate to a few eps; 1e-12 leaves ~100x."""
    rng = np.random.default_rng(int(1e6 * noise) + int(offset) + 500)
    q = _line_cloud(rng, 80, noise, offset)
    with pytest.raises(DegenerateConfigurationError):
        gp.group_state(q, "covariance")
    gs = gp.group_state(q, "variance")
    g_dot = np.r_[rng.normal(size=2), gs.sigma * rng.normal()]
    u = gp.decoupled_velocity(q, g_dot, "variance")
    u_ls = np.linalg.lstsq(gp.jacobian(q, "variance"), g_dot, rcond=None)[0].reshape(q.shape)
    assert rel(u, u_ls) <= 1e-12
    # eq. (34): a pure scaling about the moving mean keeps the robots on their line
    d = u - u.mean(axis=0)
    dev = q - q.mean(axis=0)
    assert np.allclose(d, g_dot[2] / (2 * gs.sigma) * dev, rtol=0, atol=1e-12 * np.abs(d).max())


@pytest.mark.parametrize("abstraction", [pytest.param("variance", id="variance"),
                                         pytest.param("covariance", id="covariance")])
def test_law_far_from_the_origin(abstraction):
    """Robots at 5e6 with spread 10: not coincident (the coincidence test is relative to the
    distance from the origin: sqrt(sigma) ~ 14 >> 1e-12 x 7e6), and the law matches lstsq on
    the Jacobian to 1e-9 relative, and the 80-digit exact solution (for the float positions)
    to 1e-9 relative.

    Tolerance: positions at 5e6 are resolved to ulp/2 = 4.7e-10, so the deviations from the
    mean (~10) carry a relative error ~5e-11, common to both methods; 1e-9 leaves 20x."""
    rng = np.random.default_rng(77)
    q = 5e6 + 10.0 * rng.normal(size=(60, 2))
    gs = gp.group_state(q, abstraction)
    if abstraction == "variance":
        g_dot = np.r_[rng.normal(size=2), gs.sigma * rng.normal()]
    else:
        g_dot = state_scaled_g_dot(rng, q, "entrywise")
    u = gp.decoupled_velocity(q, g_dot, abstraction).ravel()
    u_ls = np.linalg.lstsq(gp.jacobian(q, abstraction), g_dot, rcond=None)[0]
    assert rel(u, u_ls) <= 1e-9
    if abstraction == "covariance":
        assert rel(u, exact_min_norm(q, g_dot)) <= 1e-9
    else:
        # variance: J has rows mu (1/N) and sigma (2 d_i / N); u* = mu_dot + sigma_dot/(2 sigma) d_i
        with mpmath.workdps(80):
            Q = [[mpmath.mpf(float(x)) for x in row] for row in q]
            n = len(Q)
            mu = [mpmath.fsum(r[a] for r in Q) / n for a in range(2)]
            D = [[r[a] - mu[a] for a in range(2)] for r in Q]
            sigma = mpmath.fsum(x * x for r in D for x in r) / n
            c = mpmath.mpf(float(g_dot[2])) / (2 * sigma)
            ref = np.array([[float(mpmath.mpf(float(g_dot[a])) + c * r[a]) for a in range(2)] for r in D]).ravel()
        assert rel(u, ref) <= 1e-9

"""Group behaviours and the N-robot closed loop against closed forms, the paper's example
(sec. 4.1), Propositions 2-4, and measured fault behaviour."""

import functools

import numpy as np
import pytest

import groupplan as gp
from conftest import PAPER_Q0, random_configuration

VARIANCE_STATES = [[5.1, 5.7, 7.3], [10.0, 0.0, 0.4], [15.0, 0.0, 0.4]]


def paper_track():
    return gp.Track(gp.PiecewiseConstantField([0, 1, 2], VARIANCE_STATES, d=2, abstraction="variance"))


def paper_energy_closed_form():
    """Energy of the two constant fields: N |mu_dot|^2 T + N sigma_dot^2/4 int dt/sigma (sec. 3 of
    docs/design.md); sigma is linear in phase 1, so int_0^1 dt/sigma = ln(sigma0/sigma1)/|sigma_dot|."""
    n = 10
    phase1 = n * (4.9**2 + 5.7**2) + n * 6.9**2 / 4 * np.log(7.3 / 0.4) / 6.9
    phase2 = n * 5.0**2
    return phase1 + phase2


@functools.lru_cache(maxsize=None)
def paper_run_invariant_bound():
    """The paper's example simulated with dt = 1e-3 and the invariant bound (the default), made
    once for the two tests that read it (a SimulationResult; they only read it)."""
    return gp.simulate(PAPER_Q0, paper_track(), 2.0, control_period=0.01, dt=1e-3)


# ---------------------------------------------------------------- the paper's example, sec. 4.1
@pytest.mark.xdist_group("paper_run")  # the tests of that run share a worker: it is made once
def test_paper_example_group_state_at_1s_and_2s():
    """mu(1) = (10, 0), sigma(1) = 0.4, mu(2) = (15, 0) to 1e-6. The behaviour is pure
    feed-forward, so all error is the robots' RK4 error: measured 8.8e-7 with dt = 0.01 and
    8.7e-11 with dt = 1e-3 (used here), a factor 10^4 for 10x the step (4th order)."""
    r = gp.simulate(PAPER_Q0, paper_track(), 2.0, control_period=0.01, dt=1e-3, bound="paper")
    assert np.allclose(r.g[0], [5.1, 5.7, 7.3], atol=1e-12)
    assert np.abs(r.g[100] - [10, 0, 0.4]).max() <= 1e-6
    assert np.abs(r.g[200] - [15, 0, 0.4]).max() <= 1e-6
    # every robot inside the paper's circle sqrt(N sigma(t)) at every integration step
    assert r.margin.size == 2001 and r.min_margin > 0
    # the invariant bound: the outermost robot stays exactly on the circle sqrt(rho* sigma)
    r_inv = paper_run_invariant_bound()
    assert r_inv.rho == pytest.approx(2.0959, abs=1e-4)
    assert np.abs(r_inv.margin).max() <= 1e-9
    # energy against the closed form of the two fields
    assert r.energy_total == pytest.approx(paper_energy_closed_form(), rel=1e-9)


@pytest.mark.xdist_group("paper_run")  # the tests of that run share a worker: it is made once
def test_paper_example_preserves_shape():
    """Proposition 4 along the simulated run: pairwise distance ratios and directions constant."""
    r = paper_run_invariant_bound()
    iu = np.triu_indices(10, 1)
    v = (r.positions[:, :, None, :] - r.positions[:, None, :, :])[:, iu[0], iu[1]]
    length = np.linalg.norm(v, axis=2)
    scale = np.sqrt(r.g[:, 2] / r.g[0, 2])
    assert np.abs(length - length[0] * scale[:, None]).max() <= 1e-9
    assert np.abs(v / length[..., None] - v[0] / length[0][:, None]).max() <= 1e-9


def test_rk4_converges_at_fourth_order():
    """Error of sigma(1) against the exact 0.4 for dt = 0.01 and 0.005: log2 ratio ~ 4."""
    errs = [abs(gp.simulate(PAPER_Q0, paper_track(), 1.0, control_period=0.01, dt=dt).g[-1, 2] - 0.4)
            for dt in (0.01, 0.005)]
    assert 3.7 <= np.log2(errs[0] / errs[1]) <= 4.3
    e_euler = [abs(gp.simulate(PAPER_Q0, paper_track(), 1.0, control_period=0.01, dt=dt, integrator="euler").g[-1, 2] - 0.4)
               for dt in (0.01, 0.005)]
    assert 0.8 <= np.log2(e_euler[0] / e_euler[1]) <= 1.2


# ---------------------------------------------------------------- stabilisation, eq. 20-23
CASES = [pytest.param(ab, d, id=f"{ab}-{d}d") for ab in ("covariance", "variance") for d in (2, 3)]
SWEEP_CASES = [pytest.param(ab, d, id=f"{ab}-{d}d", marks=[pytest.mark.slow] if d == 3 else [])
               for ab in ("covariance", "variance") for d in (2, 3)]


def _target(d, abstraction):
    mu = np.arange(1.0, d + 1)
    Sigma = np.diag(np.arange(1.0, d + 1)) + 0.3
    return gp.pack(mu, Sigma, abstraction)


@pytest.mark.parametrize("abstraction, d", CASES)
def test_stabilisation_is_forward_euler_on_G(abstraction, d):
    """With the first-order-hold broadcast and no faults, g at the control instants is exactly
    forward Euler on G: e_k = (1 - Tc k)^k e_0 for scalar gains k (independent closed form)."""
    rng = np.random.default_rng(3)
    q0 = random_configuration(rng, 40, d, correlation=0.6)
    g_t = _target(d, abstraction)
    k, Tc = 1.5, 0.05
    beh = gp.Stabilize(g_t, gp.Gains(k, k, d=d, abstraction=abstraction), d=d, abstraction=abstraction)
    r = gp.simulate(q0, beh, 3.0, control_period=Tc, dt=Tc / 10)
    e0 = r.g[0] - g_t
    expected = g_t + (1 - Tc * k) ** np.arange(r.t.size)[:, None] * e0
    assert np.abs(r.g - expected).max() <= 1e-8 * np.abs(e0).max()
    assert np.allclose(r.g_dot_realised, r.g_dot_cmd, rtol=1e-9, atol=1e-9 * np.abs(e0).max())


@pytest.mark.slow
@pytest.mark.parametrize("abstraction, d", SWEEP_CASES)
def test_proposition3_from_random_starts(abstraction, d):
    """Propositions 2 and 3: from 12 random configurations g converges, V of eq. (31) never
    increases, and every robot stays within Proposition 2's bound about mu_d."""
    rng = np.random.default_rng(11)
    g_t = _target(d, abstraction)
    K = np.eye(d) * 2.0 + 0.5 * (np.ones((d, d)) - np.eye(d)) * 0.5
    beh = gp.Stabilize(g_t, gp.Gains(K, 2.0, d=d, abstraction=abstraction), d=d, abstraction=abstraction)
    for _ in range(12):
        q0 = random_configuration(rng, int(rng.integers(d + 1, 300)), d) * rng.uniform(0.2, 5)
        r = gp.simulate(q0, beh, 10.0, control_period=0.02)
        V = beh.lyapunov(r.g)
        assert np.diff(V).max() <= 1e-12 * V[0]
        assert np.abs(r.g[-1] - g_t).max() <= 1e-6 * max(1.0, np.sqrt(V[0]))
        L = V[0]
        trace_d = float(np.trace(gp.unpack(g_t, d, "covariance")[1])) if abstraction == "covariance" else g_t[d]
        bound = np.sqrt(r.n_robots * (trace_d + d * np.sqrt(2 * L))) + np.sqrt(2 * L)
        assert np.linalg.norm(r.positions - g_t[:d], axis=2).max() <= bound


def test_gains_validation():
    with pytest.raises(gp.InputError, match="K_mu must be symmetric"):
        gp.Gains([[1, 0.5], [0, 1]], 1.0, d=2, abstraction="covariance")
    with pytest.raises(gp.InputError, match="K_mu must be positive definite"):
        gp.Gains([[1, 0], [0, -1]], 1.0, d=2, abstraction="covariance")
    with pytest.raises(gp.InputError, match=r"k_sigma must be a positive number <= 1e\+06 or 3 of them"):
        gp.Gains(1.0, [1, 0, 1], d=2, abstraction="covariance")
    with pytest.raises(gp.InputError, match=r"k_sigma must be a positive number <= 1e\+06 or 1 of them"):
        gp.Gains(1.0, -1.0, d=2, abstraction="variance")
    with pytest.raises(gp.InputError, match="g_target: Sigma must be positive definite"):
        gp.Stabilize([0, 0, 1, 2, 1], {"K_mu": 1.0, "k_sigma": 1.0}, d=2, abstraction="covariance")
    with pytest.raises(gp.InputError, match="unknown keys"):
        gp.Stabilize([0, 0, 1], {"K_mu": 1.0, "k_sgima": 1.0}, d=2, abstraction="variance")
    with pytest.raises(gp.InputError, match="needs gains"):
        gp.Stabilize([0, 0, 1], None, d=2, abstraction="variance")


# ---------------------------------------------------------------- tracking, eq. 24-27
@pytest.mark.slow
def test_tracking_error_decays_at_the_feedback_rate():
    """From a displaced start, the tracking error decays like (1 - Tc k)^(t/Tc) ~ exp(-k t) down
    to the floor of the sampled loop: the feed-forward is held over a period while the
    reference curves, so the floor is O(Tc |g_d''| / k) and halves when Tc halves."""
    ref = gp.FunctionReference(lambda t: np.array([np.cos(t), np.sin(t), 1.0 + 0.5 * np.sin(t)]),
                               lambda t: np.array([-np.sin(t), np.cos(t), 0.5 * np.cos(t)]), d=2, abstraction="variance")
    k = 2.0
    floors = []
    for Tc in (0.01, 0.005):
        r = gp.simulate(PAPER_Q0 * 0.3, gp.Track(ref, {"K_mu": k, "k_sigma": k}), 8.0, control_period=Tc, dt=Tc / 4)
        err = np.array([np.linalg.norm(g - ref(t)) for g, t in zip(r.g, r.t)])
        predicted = err[0] * (1 - Tc * k) ** np.arange(r.t.size)
        assert err[0] > 1.0
        assert np.all(err <= predicted + Tc)  # |g_d''| <= 1.12, so the floor is below Tc
        floors.append(err[r.t >= 6.0].max())  # transient e^{-12} err0 ~ 1e-5 by then
    assert 1.7 <= floors[0] / floors[1] <= 2.3


# ---------------------------------------------------------------- faults, measured
def _cloud(n=200, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 2)) @ np.array([[2.0, 0.0], [1.0, 1.0]]) + [3.0, -2.0]


@pytest.mark.parametrize("abstraction", ["covariance", "variance"])
def test_stuck_robots_the_rest_still_stabilise(abstraction):
    """20 % of robots ignore every command; the feedback makes the others reach a reachable
    target anyway (measured final error 3.9e-6 covariance, 4.1e-6 variance after 10 s)."""
    q0 = _cloud()
    gs = gp.group_state(q0)
    target = gp.pack(gs.mu + [2.0, 1.0], 2.0 * gs.Sigma, abstraction)
    beh = gp.Stabilize(target, gp.Gains(2.0, 2.0, d=2, abstraction=abstraction), d=2, abstraction=abstraction)
    stuck = tuple(range(0, 200, 5))
    r = gp.simulate(q0, beh, 10.0, control_period=0.01, faults=gp.Faults(stuck=stuck))
    assert np.abs(r.g[-1] - target).max() <= 1e-4
    assert np.all(r.q_final[list(stuck)] == q0[list(stuck)])  # they really did not move
    assert np.all(r.speed_max[list(stuck)] == 0)
    # without feedback (feed-forward of the same displacement) the stuck robots leave an error
    r_ff = gp.simulate(q0, gp.Track(gp.PiecewiseConstantField([0, 10], [r.g[0], target], d=2, abstraction=abstraction)),
                       10.0, control_period=0.01, faults=gp.Faults(stuck=stuck))
    assert np.abs(r_ff.g[-1] - target).max() > 0.1


def test_noise_and_delay_keep_tracking_error_bounded():
    """Noise std 0.02 on the broadcast and a 3-period delay: the tracking error of a moving
    reference stays bounded (measured max 6.9e-3 over t >= 2 s; 3.6e-14 without faults, the
    reference being linear) and the run records the noisy, delayed broadcast."""
    ref = gp.FunctionReference(lambda t: np.array([t, 0.5 * t, 2.0, 0.5, 1.0]),
                               lambda t: np.array([1.0, 0.5, 0.0, 0.0, 0.0]), d=2, abstraction="covariance")
    q0 = _cloud()
    gs = gp.group_state(q0)
    q0 = (q0 - gs.mu) @ np.linalg.inv(np.linalg.cholesky(gs.Sigma)).T @ np.linalg.cholesky([[2.0, 0.5], [0.5, 1.0]]).T
    beh = gp.Track(ref, gp.Gains(2.0, 2.0, d=2, abstraction="covariance"))
    r = gp.simulate(q0, beh, 6.0, control_period=0.01, faults=gp.Faults(broadcast_noise=0.02, delay=3, seed=4))
    err = np.array([np.abs(g - ref(t)).max() for g, t in zip(r.g, r.t)])
    assert err[200:].max() <= 0.1
    assert err[200:].max() > 1e-3  # the faults do act
    assert np.abs(r.g_broadcast - r.g[:-1]).max() > 0.02  # noisy and delayed broadcast recorded


def test_dropouts_g_reconverges():
    """A quarter of the robots leave at t = 3 s: g jumps (it is now over the others) and the
    feedback brings it back to the target (measured: jump 0.088, final error 4.8e-7 at 9 s)."""
    q0 = _cloud()
    target = np.array([6.0, 1.0, 3.0, 1.0, 2.0])
    beh = gp.Stabilize(target, gp.Gains(2.0, 2.0, d=2, abstraction="covariance"), d=2, abstraction="covariance")
    gone = list(range(0, 50))
    r = gp.simulate(q0, beh, 9.0, control_period=0.01, faults=gp.Faults(dropouts=((3.0, gone),)))
    k2 = 300
    assert np.abs(r.g[k2 - 1] - target).max() < 0.05
    assert np.abs(r.g[k2] - target).max() > 0.05  # the jump
    assert np.abs(r.g[-1] - target).max() <= 1e-3
    assert not r.present[gone].any() and r.present[50:].all()
    assert np.all(r.q_final[gone] == r.positions[k2, gone])


# ---------------------------------------------------------------- errors are never hidden
def test_degenerate_collapse_raises_with_time():
    """A reference that flattens Sigma to a line at t = 1: the run stops and names the time."""
    ref = gp.FunctionReference(lambda t: np.array([0, 0, 1.0, 0, 1.0 - t]),
                               lambda t: np.array([0, 0, 0, 0, -1.0]), d=2, abstraction="covariance")
    q0 = _cloud()
    gs = gp.group_state(q0)
    q0 = (q0 - gs.mu) @ np.linalg.inv(np.linalg.cholesky(gs.Sigma)).T
    with pytest.raises(gp.SimulationError, match=r"t = (0\.99|1)\b.*(degenerate|outside G)"):
        gp.simulate(q0, gp.Track(ref), 1.5, control_period=0.01)


def test_nan_and_blowup_raise():
    beh_nan = gp.Track(gp.FunctionReference(lambda t: np.zeros(3) + [0, 0, 1], lambda t: np.array([np.nan, 0, 0]),
                                            d=2, abstraction="variance"))
    with pytest.raises(gp.InputError, match="g_dot_d"):
        gp.simulate(PAPER_Q0, beh_nan, 0.1)
    class Exploding:
        dim, abstraction = 2, "variance"
        def __call__(self, t, g):
            return np.array([0.0, 0.0, 1e3 * g[2]])
    with pytest.raises(gp.SimulationError, match="blew up"):
        gp.simulate(PAPER_Q0, Exploding(), 1.0, control_period=0.01)


def test_bad_settings_raise():
    tr = paper_track()
    with pytest.raises(gp.InputError, match="whole number of control periods"):
        gp.simulate(PAPER_Q0, tr, 1.005, control_period=0.01)
    with pytest.raises(gp.InputError, match=r"dt must divide the control period .*got control_period = 0\.01 s, "
                                            r"dt = 0\.003 s \(3\.33333 steps\)"):
        gp.simulate(PAPER_Q0, tr, 1.0, control_period=0.01, dt=0.003)
    with pytest.raises(gp.InputError, match="integrator must be one of"):
        gp.simulate(PAPER_Q0, tr, 1.0, integrator="rk45")
    with pytest.raises(gp.InputError, match=r"faults.stuck must be robot indices in \[0, 9\]"):
        gp.simulate(PAPER_Q0, tr, 1.0, faults=gp.Faults(stuck=(3, 12)))
    with pytest.raises(gp.InputError, match="faults.delay"):
        gp.simulate(PAPER_Q0, tr, 1.0, faults=gp.Faults(delay=-1))
    with pytest.raises(gp.InputError, match="behavior is for d = 2"):
        gp.simulate(np.random.default_rng(0).normal(size=(5, 3)), tr, 1.0)
    with pytest.raises(gp.InputError, match="behavior must be callable"):
        gp.simulate(PAPER_Q0, lambda t, g: g, 1.0)


def test_large_n_records_a_subset():
    """N = 20 000: 1000 robots recorded by default and a speed maximum for every robot;
    containment margin of the invariant bound stays at 0 (the outermost robot on the ellipse)."""
    rng = np.random.default_rng(9)
    q0 = random_configuration(rng, 20_000, 2, correlation=0.8)
    gs = gp.group_state(q0)
    target = gp.pack(gs.mu + 5.0, 0.25 * gs.Sigma, "covariance")
    beh = gp.Stabilize(target, gp.Gains(1.0, 1.0, d=2, abstraction="covariance"), d=2, abstraction="covariance")
    r = gp.simulate(q0, beh, 1.0, control_period=0.02)
    assert r.positions.shape == (51, 1000, 2)
    assert r.speed_max.shape == (20_000,)
    assert abs(r.min_margin) <= 1e-9


def test_the_geodesic_as_a_reference_is_tracked_exactly():
    """docs/design.md sec. 4: along the Bures-Wasserstein geodesic every robot moves at constant
    velocity, so robots that hold the velocity they compute (hold='velocity') realise it exactly:
    the energy is N W2^2 / T to 1e-9 and the final state is the target's, for any control period."""
    q0 = PAPER_Q0
    g0 = gp.group_state(q0).vector
    g1 = np.array([15.0, 2.0, 0.6, 0.3, 0.4])
    geo = gp.Geodesic(g0, g1, 2.0, d=2, abstraction="covariance")
    r = gp.simulate(q0, gp.Track(geo, gp.Gains(2.0, 2.0)), 2.0, control_period=0.05, hold="velocity")
    assert r.energy_total == pytest.approx(geo.energy(10), rel=1e-9)
    assert np.allclose(r.g[-1], g1, atol=1e-9)
    assert geo.energy(10) == pytest.approx(gp.geodesic_energy(g0, g1, 2.0, 10, 2, "covariance"), rel=1e-14)


def test_diameter_over_the_hull_is_the_brute_force_widest_pair():
    """The grouping monitor's widest pair (over the convex hull's vertices) against scipy's pdist
    over every pair: random clouds, a line (no hull), two robots, coincident robots."""
    from scipy.spatial.distance import pdist

    from groupplan.simulate.monitors import diameter

    rng = np.random.default_rng(11)
    clouds = [rng.normal(size=(n, 2)) * rng.uniform(0.1, 10, 2) for n in (3, 10, 300)]
    clouds += [np.outer(rng.uniform(-5, 5, 50), [0.6, -0.8]) + [1.0, 2.0], np.array([[0.0, 0.0], [3.0, 4.0]]),
               np.zeros((5, 2)), np.outer(rng.uniform(0, 1, 9), [0.0, 1.0])]
    for q in clouds:
        assert diameter(q) == pytest.approx(pdist(q).max(), rel=1e-12, abs=1e-15)

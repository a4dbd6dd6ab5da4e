"""The compiled large-N kernels (groupplan._fast, numba) against the numpy path they replace.

The numpy path is the reference: each kernel is compared with the same formula written with
numpy on random inputs (sizes that are not a multiple of the block, so the last partial block is
covered), and whole closed-loop runs are made twice, once with the kernels and once without, and
compared field by field. Tolerances: both paths evaluate the same expressions in a different
order (blocked sums, fused multiply-adds), so values agree to a few hundred ulps of the summed
magnitudes; 1e-12 relative is used throughout, orders of magnitude below anything a promise
depends on and far above the rounding (about 1e-14 measured).
"""

import numpy as np
import pytest

import groupplan as gp
from groupplan import _fast
from groupplan.abstraction.base import moments as numpy_moments
from groupplan.behaviors import Gains, Track
from groupplan.simulate import Clearance
from groupplan.simulate.hold import hold_of
from groupplan.simulate.integrators import integrator_of
from groupplan.simulate.run import ClosedLoop

pytest.importorskip("numba")

#: Loading numba and the cached kernels costs a process about a second, and small_swarm is planned
#: once per process: this module's tests share one worker (pytest-xdist, --dist loadgroup).
pytestmark = pytest.mark.xdist_group("compiled")

RTOL = 1e-12


@pytest.fixture
def compiled_always(monkeypatch):
    """Every 2-D run uses the kernels, however small."""
    monkeypatch.setattr(_fast, "MIN_ROBOTS", 0)


@pytest.fixture
def numpy_always(monkeypatch):
    monkeypatch.setattr(_fast, "MIN_ROBOTS", 10**18)


def cloud(n, offset=(0.0, 0.0), seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 2)) @ np.array([[3.0, 0.0], [1.2, 0.4]])
    return q + np.asarray(offset)


@pytest.mark.parametrize("offset", [(0.0, 0.0), (1e3, -2e3), (5e6, 5e6)])
def test_moments_match_numpy_far_from_the_origin(offset):
    """Shifted by the first robot and summed in blocks, the moments keep numpy's two-pass accuracy
    far from the origin: mu to 1e-12 of the spread (plus an ulp of the offset), Sigma to 1e-12."""
    q = cloud(12_345, offset)
    mu, Sigma = _fast.moments(q)
    mu_ref, Sigma_ref, _ = numpy_moments(q)
    spread = np.sqrt(np.trace(Sigma_ref))
    assert np.abs(mu - mu_ref).max() <= RTOL * spread + 4e-16 * np.abs(offset).max()
    assert np.abs(Sigma - Sigma_ref).max() <= RTOL * np.trace(Sigma_ref)


def test_moments_pass_a_nan_on():
    """No finite-math assumption in the moments: a NaN position gives NaN moments, which the group
    node turns into a SimulationError."""
    q = cloud(5000)
    q[1234, 1] = np.nan
    mu, Sigma = _fast.moments(q)
    assert np.isnan(mu[1]) and np.isnan(Sigma).any()


def reference_step(q, A, c, mu, W, bound, h, speed2_max):
    """The compiled step's formulas with numpy."""
    m = np.einsum("ij,ij->i", (q - mu) @ W.T, (q - mu) @ W.T)
    u = q @ A + c
    s2 = np.einsum("ij,ij->i", u, u)
    n = q.shape[0]
    return {"form": m.max(), "at": int(np.argmax(m)), "outside": m > bound, "power": s2.sum(), "top": s2.max(),
            "mean_u": u.mean(axis=0), "cross": (q - mu).T @ u / n, "q": q + h * u, "u": u,
            "speed2_max": np.maximum(speed2_max, s2)}


def step_inputs(n, seed=3):
    rng = np.random.default_rng(seed)
    q = cloud(n, (10.0, -4.0), seed)
    mu, Sigma = numpy_moments(q)[:2]
    W = np.linalg.inv(np.linalg.cholesky(Sigma))
    A, c = rng.normal(size=(2, 2)), rng.normal(size=2)
    speed2_max = rng.uniform(0, 20, n)
    return q, A, c, mu, W, speed2_max


@pytest.mark.parametrize("n", [3, 511, 513, 20_001])
def test_held_step_matches_the_numpy_formulas(n):
    q, A, c, mu, W, speed2_max = step_inputs(n)
    bound = 4.0  # about 13 % of a Gaussian cloud's robots lie beyond it: some are marked outside
    ref = reference_step(q, A, c, mu, W, bound, 0.01, speed2_max)
    outside, u = np.zeros(n, bool), np.empty_like(q)
    form, at, power, top, mean_u, cross = _fast.held_step(q, A, c, mu, W, bound, outside, 0.01, speed2_max, u)
    assert form == pytest.approx(ref["form"], rel=RTOL) and at == ref["at"]
    assert np.array_equal(outside, ref["outside"])
    assert power == pytest.approx(ref["power"], rel=RTOL) and top == pytest.approx(ref["top"], rel=RTOL)
    assert np.allclose(mean_u, ref["mean_u"], rtol=RTOL, atol=RTOL * np.abs(ref["u"]).max())
    assert np.allclose(cross, ref["cross"], rtol=RTOL, atol=RTOL * np.abs(ref["cross"]).max())
    assert np.allclose(q, ref["q"], rtol=RTOL, atol=0) and np.allclose(u, ref["u"], rtol=RTOL, atol=RTOL)
    assert np.allclose(speed2_max, ref["speed2_max"], rtol=RTOL, atol=0)


def test_held_substep_measures_then_moves():
    q, A, c, mu, W, _ = step_inputs(7_777)
    u = q @ A + c
    m = np.einsum("ij,ij->i", (q - mu) @ W.T, (q - mu) @ W.T)
    expected = q + 0.02 * u
    outside = np.zeros(len(q), bool)
    form, at = _fast.held_substep(q, u, mu, W, 5.0, outside, 0.02)
    assert form == pytest.approx(m.max(), rel=RTOL) and at == int(np.argmax(m))
    assert np.array_equal(outside, m > 5.0)
    assert np.allclose(q, expected, rtol=RTOL, atol=0)


@pytest.mark.parametrize("name", ["swarm_100k", "obstacle_field", "s_bend"])
def test_workspace_clearance_matches_numpy(name, monkeypatch):
    """The free cells' clearance by the kernel against the numpy loop over edges, on points inside
    and outside every cell (obstacles are added by numpy on both paths)."""
    ws = gp.missions.load(name).workspace
    lo, hi = ws.bounds.vertices.min(axis=0), ws.bounds.vertices.max(axis=0)
    q = np.random.default_rng(5).uniform(lo - 1.0, hi + 1.0, size=(30_001, 2))
    monkeypatch.setattr(_fast, "MIN_ROBOTS", 0)
    fast = ws.clearance(q, 0.1)
    monkeypatch.setattr(_fast, "MIN_ROBOTS", 10**18)
    ref = ws.clearance(q, 0.1)
    assert (fast < 0).sum() > 0 and (fast > 0).sum() > 0
    assert np.abs(fast - ref).max() <= RTOL * ws.extent


def _closed_loop(mission, plan, n_sub, rho_scale=1.0, steps=60):
    ab = mission.abstraction
    n = mission.q0.shape[0]
    loop = ClosedLoop(mission.q0.copy(), Track(plan, Gains(2.0, 2.0, abstraction=ab)), ab,
                      hold_of("velocity", ab, integrator_of("rk4"), "auto"), 0.02, n_sub, steps,
                      faults=gp.Faults(), stuck=np.zeros(n, bool), drops=[], rho=rho_scale * (plan.rho or 1.0),
                      record=np.arange(0, n, 7), snapshots=3,
                      monitors=[Clearance(mission.workspace, mission.robot_radius, n)])
    for k in range(steps):
        loop.period(k)
    return loop, loop.result("invariant", "rk4")


@pytest.fixture(scope="module")
def small_swarm():
    from groupplan.bench import _disc_mission

    mission = _disc_mission(3_001)
    return mission, gp.plan(mission)


@pytest.mark.parametrize("n_sub", [1, 3])
@pytest.mark.parametrize("rho_scale", [1.0, 0.7])
def test_a_closed_loop_run_is_the_same_on_both_paths(small_swarm, monkeypatch, n_sub, rho_scale):
    """The same run with the kernels and with numpy: group states, containment margins (with
    rho_scale 0.7 robots leave the set and both mark the same ones), speeds, energy, realised
    velocities, clearances and final positions agree to 1e-12; one to three steps a period."""
    mission, plan = small_swarm
    monkeypatch.setattr(_fast, "MIN_ROBOTS", 0)
    fast_loop, fast = _closed_loop(mission, plan, n_sub, rho_scale)
    monkeypatch.setattr(_fast, "MIN_ROBOTS", 10**18)
    ref_loop, ref = _closed_loop(mission, plan, n_sub, rho_scale)
    assert fast_loop.compiled and not ref_loop.compiled
    scale = np.abs(ref.g).max()
    for field in ("g", "g_broadcast", "g_dot_cmd", "g_dot_realised", "positions", "q_final"):
        assert np.allclose(getattr(fast, field), getattr(ref, field), rtol=RTOL, atol=RTOL * scale), field
    for field in ("margin", "speed", "speed_max", "energy"):
        assert np.allclose(getattr(fast, field), getattr(ref, field), rtol=RTOL, atol=RTOL), field
    assert np.allclose(fast.monitors["free space"], ref.monitors["free space"], rtol=RTOL, atol=RTOL)
    assert np.array_equal(fast_loop.containment.outside, ref_loop.containment.outside)
    assert (fast_loop.containment.count > 0) == (rho_scale < 1.0)
    assert fast.summaries["containment"]["where"] == ref.summaries["containment"]["where"]
    assert np.allclose(fast.snapshots, ref.snapshots, equal_nan=True)


def test_runs_fall_back_to_numpy_without_numba(small_swarm, monkeypatch):
    """A broken numba install is not fatal: a run that would use the kernels takes the numpy path
    and gives the numpy path's result."""
    mission, plan = small_swarm
    monkeypatch.setattr(_fast, "MIN_ROBOTS", 10**18)
    _, ref = _closed_loop(mission, plan, 1, steps=10)
    monkeypatch.setattr(_fast, "MIN_ROBOTS", 0)
    monkeypatch.setattr(_fast, "_kernels", None)
    monkeypatch.setattr(_fast, "_failed", ImportError("no numba"))
    assert not _fast.available(10**6)
    loop, res = _closed_loop(mission, plan, 1, steps=10)
    assert not loop.compiled and np.array_equal(res.q_final, ref.q_final) and np.array_equal(res.margin, ref.margin)


def test_the_free_space_monitor_is_exact_near_the_boundary_and_a_bound_elsewhere():
    """The incremental free-space monitor against brute force at every step: robots fly in their
    own directions towards and through the walls; the monitor's worst value equals the exact minimum whenever that is
    below the band, is a lower bound otherwise, and it counts exactly the robots ever outside, at a step or on the
    straight segment between two steps (every robot's segment tested exactly here, Workspace.segments_clearance)."""
    ws = gp.missions.load("s_bend").workspace
    rng = np.random.default_rng(11)
    cell = ws.free_cells[0]
    lo, hi = cell.vertices.min(axis=0), cell.vertices.max(axis=0)
    q = rng.uniform(lo, hi, size=(4000, 2))
    q = q[ws.clearance(q, 0.1) > 0]
    monitor = Clearance(ws, 0.1, len(q))
    ever_out = np.zeros(len(q), bool)
    velocity = rng.normal(size=q.shape)  # each robot its own: far ones can overtake near ones
    checked_exact = 0
    prev = prev_exact = None
    reach = 0.001 * ws.extent * np.sqrt((velocity ** 2).sum(axis=1))  # each robot's step
    for step in range(300):
        exact = ws.clearance(q, 0.1)
        ever_out |= exact < monitor.limit
        between = np.zeros(len(q), bool)
        if prev is not None:  # a robot farther from the boundary than its step, at one end, cannot cross it
            maybe = np.flatnonzero(np.minimum(prev_exact, exact) < reach)
            gap, obstacle = ws.segments_clearance(prev[maybe], q[maybe], 0.1)
            between[maybe] = ((gap > 0) | (obstacle < monitor.limit)) & ~ever_out[maybe]
            ever_out |= between
        value = monitor(step * 0.01, q, None)
        if between.any():  # a robot left and came back between two steps: deeper than either step says
            assert value < monitor.limit and value <= exact.min() + 1e-12
        elif exact.min() < monitor.band:
            assert value == pytest.approx(exact.min(), rel=0, abs=1e-12)
            checked_exact += 1
        else:
            assert value <= exact.min() + 1e-12
        move = 0.001 * ws.extent * velocity  # several steps between full evaluations
        prev, prev_exact, q = q, exact, q + move
        monitor.moved(np.sqrt((move ** 2).sum(axis=1)).max())
    assert checked_exact > 100 and ever_out.sum() > 0
    assert np.array_equal(monitor.outside, ever_out)


def test_the_free_space_monitor_sees_the_fastest_robot_leave():
    """The worst case of the incremental monitor: the fastest robot starts beyond the near set
    (clearance 1.6 band) and flies straight out of the free space, while the others sit near the
    wall. It moves 0.1 band a step, so half a band (the re-evaluation trigger) is only reached on
    the fifth step; it must still be seen the moment it is out, with its exact clearance."""
    ws = gp.Workspace([[0.0, 100.0], [0.0, 100.0]])
    band = 0.02 * ws.extent
    q = np.array([[50.0, 0.3 * band], [60.0, 0.4 * band], [20.0, 1.6 * band], [50.0, 50.0]])
    monitor = Clearance(ws, 0.0, len(q))
    for step in range(25):
        exact = ws.clearance(q, 0.0)
        value = monitor(step * 0.01, q, None)
        if exact.min() < band:
            assert value == pytest.approx(exact.min(), rel=0, abs=1e-12)
        q[2, 1] -= 0.1 * band  # only robot 2 moves
        monitor.moved(0.1 * band)
    assert exact[2] < 0 and np.flatnonzero(monitor.outside).tolist() == [2]

"""The obstacle lines' distance bound against exact polygon distances, and the enclosures' numeric
support functions against dense outlines of their sets."""

import numpy as np
import pytest

import groupplan as gp
from groupplan.planner.enclosure import EllipseEnclosure, HullEnclosure
from groupplan.planner.lines import DIRECTIONS, ObstacleLines
from groupplan.planner.ocp import Start
from groupplan.planner.precheck import convex_gap


def _mission(q):
    data = {"abstraction": "covariance", "robots": {"positions": q.tolist()}, "horizon": {"T": 2.0},
            "target": {"mu": [5.0, 0.0], "Sigma": [[0.5, 0.1], [0.1, 0.3]]},
            "workspace": {"bounds": [[-20.0, 20.0], [-20.0, 20.0]]}}
    return gp.problem_from_dict(data)


def test_the_gap_bound_is_below_the_exact_distance_and_close_to_it():
    """Random hulls over random intervals against a disc and a polygon: the bound never exceeds
    the exact distance between the obstacle and the hull of both knots' vertices (convex_gap, by
    separating axes and edge distances), and is below it by at most the sets' reach from the
    origin times the half-spacing of the directions (pi / DIRECTIONS); where they overlap the
    bound is negative too."""
    rng = np.random.default_rng(5)
    obstacles = [gp.Disc([3.0, 1.0], 0.8, name="d"),
                 gp.ConvexPolygon([[-3.0, -2.0], [-1.5, -2.5], [-1.0, -1.0], [-2.5, -0.5]], name="p")]
    lines = ObstacleLines(obstacles, K=1, slots=1)
    hull = HullEnclosure(8)
    worst = 0.0
    for _ in range(40):
        q = rng.normal(size=(12, 2)) * rng.uniform(0.2, 1.0)
        st = Start.of(_mission(q))
        mu = rng.uniform(-3, 3, size=(2, 2))
        Phi = np.eye(2) + 0.4 * rng.normal(size=(2, 2, 2))
        gap = lines.gaps(hull.support(mu, Phi, st, lines.U))[0][:, 0]
        pts = np.vstack([hull.numeric_points(mu[k], Phi[k], st) for k in (0, 1)])
        from scipy.spatial import ConvexHull

        poly = pts[ConvexHull(pts).vertices]
        for o, obs in enumerate(obstacles):
            exact = convex_gap(poly, obs)
            reach = max(np.linalg.norm(pts, axis=1).max(), 5.0)
            assert gap[o] <= exact + 1e-12
            if exact > 0:
                assert gap[o] >= exact - 2 * reach * np.pi / DIRECTIONS
                worst = max(worst, exact - gap[o])
            else:
                assert gap[o] <= 1e-12
    assert worst > 0  # the bound is not exact, and the test can tell


@pytest.mark.parametrize("abstraction", ["covariance", "variance"])
def test_the_ellipse_support_matches_its_outline(abstraction):
    """The enclosing ellipse's (circle's) numeric support function equals the largest projection of
    a dense outline of it (10^5 points; the outline's polygon is inside, so the exact value is
    above it by at most the chord's sagitta, rel 1e-9)."""
    rng = np.random.default_rng(2)
    q = rng.normal(size=(15, 2)) * [1.0, 0.4]
    data = _mission(q).to_dict()
    data["abstraction"] = abstraction
    if abstraction == "variance":
        data["target"] = {"mu": [5.0, 0.0], "sigma": 0.4}
    data["constraints"] = {"bound": "invariant"}
    mission = gp.problem_from_dict(data)
    st = Start.of(mission)
    enc = EllipseEnclosure("invariant", mission.abstraction)
    U = np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 37)), np.sin(np.linspace(0, 2 * np.pi, 37))])
    mu = np.array([[0.5, -0.2], [1.0, 2.0]])
    scale = np.array([[[1.2, 0.0], [0.0, 1.2]], [[0.7, 0.0], [0.0, 0.7]]])
    Phi = scale if abstraction == "variance" else scale + np.array([[[0, 0.3], [0.3, 0]], [[0, -0.2], [0.1, 0]]])
    ab = mission.abstraction
    got = enc.support(mu, Phi, st, U)
    for k in range(2):
        S = ab.moved_spread(ab.spread_of(st.Sigma0), Phi[k])
        outline = ab.outline(mu[k], S, st.rho, 100_001)
        dense = (outline @ U.T).max(axis=0)
        assert np.all(got[k] >= dense - 1e-12)
        assert np.allclose(got[k], dense, rtol=1e-9, atol=1e-9)

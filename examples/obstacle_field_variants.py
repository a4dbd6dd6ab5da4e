"""Plan and track random variants of the obstacle_field mission: is a feasible mission planned?

Each variant moves the shipped mission's two discs and two polygons by up to 0.7 m (uniform, per
obstacle), draws the separation in [0.20, 0.28] m and a new jitter seed for the start grid. A
variant is *passed* when it plans and its tracked run keeps every promise (every robot in the
free space at every step, the separation kept, the target reached), as ``groupplan plan`` checks.

IPOPT's "infeasible" is a local verdict: from the first route around the obstacles 6 of these 20
variants were refused, although each one plans from a route with more room. The planner now
tries wider routes after such a refusal (``plan.info["routes"]`` says how many it took).

Run: ``python examples/obstacle_field_variants.py [count]`` (default 20; about 4 minutes on a
2-core machine). Exits 1 if any variant fails, naming it.
"""

import re
import sys
import time
import tomllib
import warnings

import numpy as np

import groupplan as gp

POLYGONS = ("[[6.5, 1.0], [10.0, 1.5], [9.0, 5.0], [6.8, 4.0]]",
            "[[2.0, 7.0], [5.5, 8.0], [4.5, 11.5], [1.5, 10.0]]")


def variant(i):
    """The i-th variant, as a Mission (seeded: the same variant every time)."""
    rng = np.random.default_rng(100 + i)
    text = gp.missions.path("obstacle_field").read_text()
    d = rng.uniform(-0.7, 0.7, size=(4, 2))
    text = text.replace("center = [5.0, 4.5]", f"center = [{5.0 + d[0, 0]:.3f}, {4.5 + d[0, 1]:.3f}]")
    text = text.replace("center = [9.5, 9.0]", f"center = [{9.5 + d[1, 0]:.3f}, {9.0 + d[1, 1]:.3f}]")
    for poly, shift in zip(POLYGONS, d[2:]):
        moved = re.sub(r"\[([0-9.]+), ([0-9.]+)\]",
                       lambda m: f"[{float(m.group(1)) + shift[0]:.3f}, {float(m.group(2)) + shift[1]:.3f}]", poly)
        text = text.replace(poly, moved)
    separation = rng.uniform(0.2, 0.28)
    text = text.replace("separation = 0.2", f"separation = {separation:.3f}")
    text = text.replace("seed = 7", f"seed = {int(rng.integers(1, 1000))}")
    data = tomllib.loads(text)
    data["name"] = f"obstacle_field variant {i}"
    return gp.problem_from_dict(data)


def run(indices=range(20), out=sys.stdout):
    """Plan and track each variant; one row each: ``{"variant", "separation", "status", "routes",
    "seconds", "energy", "passed", "failure"}``."""
    rows = []
    for i in indices:
        mission = variant(i)
        t0 = time.perf_counter()
        row = {"variant": i, "separation": mission.constraints.separation, "routes": None, "energy": np.nan,
               "passed": False, "failure": ""}
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                plan = gp.plan(mission)
                run = gp.track(mission, plan)
            row.update(status=plan.status, routes=plan.info["routes"], energy=plan.energy, passed=run.passed,
                       failure="; ".join(p.line() for p in run.broken))
        except gp.GroupPlanError as exc:
            row.update(status=type(exc).__name__, failure=str(exc))
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
        print(f"variant {i:2d}  separation {row['separation']:.3f}  {row['status']:<22} routes {row['routes']}  "
              f"{row['seconds']:5.1f} s  energy {row['energy']:9.6g}  passed {row['passed']}  {row['failure'][:120]}",
              file=out, flush=True)
    return rows


if __name__ == "__main__":
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    rows = run(range(count))
    failed = [r["variant"] for r in rows if not r["passed"]]
    print(f"{len(rows) - len(failed)} of {len(rows)} variants planned and tracked with every promise kept"
          + (f"; failed: {failed}" if failed else ""))
    sys.exit(1 if failed else 0)

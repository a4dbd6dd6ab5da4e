"""What the feedback does under faults: the figures of the tracking issue, measured.

Four runs of 200 robots (covariance abstraction, K_mu = 2 I, k_sigma = 2, control period 0.01 s,
RK4 with dt = 0.01 s), each printed with its error, worst containment margin (invariant bound,
docs/design.md sec. 5) and energy:

* stuck:    20 % of the robots ignore every command; stabilisation to a reachable target;
* noise+delay: broadcast noise std 0.02 and a 3-period delay while tracking a moving reference;
* dropout:  a quarter of the robots leave at t = 3 s; stabilisation;
* nominal:  the same tracking run without faults, for comparison.

    python examples/faults.py
"""

import argparse

import numpy as np

import groupplan as gp


def cloud(n=200, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 2)) @ np.array([[2.0, 0.0], [1.0, 1.0]]) + [3.0, -2.0]


def moving_reference():
    return gp.FunctionReference(lambda t: np.array([t, 0.5 * t, 2.0, 0.5, 1.0]),
                                lambda t: np.array([1.0, 0.5, 0.0, 0.0, 0.0]), d=2, abstraction="covariance")


def on_reference(q):
    """The cloud recoloured to the reference's initial Sigma, centred at its mean."""
    gs = gp.group_state(q)
    L = np.linalg.cholesky(gs.Sigma)
    return (q - gs.mu) @ np.linalg.inv(L).T @ np.linalg.cholesky([[2.0, 0.5], [0.5, 1.0]]).T


def run():
    gains = gp.Gains(2.0, 2.0, d=2, abstraction="covariance")
    rows = {}
    q0 = cloud()
    gs = gp.group_state(q0)

    target = gp.pack(gs.mu + [2.0, 1.0], 2.0 * gs.Sigma, "covariance")
    stuck = tuple(range(0, 200, 5))
    r = gp.simulate(q0, gp.Stabilize(target, gains, d=2, abstraction="covariance"), 10.0, control_period=0.01,
                    faults=gp.Faults(stuck=stuck))
    rows["stuck 20%"] = {"error": float(np.abs(r.g[-1] - target).max()), "what": "final |g - g_target|",
                         "margin": r.min_margin, "energy": r.energy_total}

    ref = moving_reference()
    for name, faults in [("nominal tracking", None),
                         ("noise 0.02 + delay 3", gp.Faults(broadcast_noise=0.02, delay=3, seed=4))]:
        r = gp.simulate(on_reference(q0), gp.Track(ref, gains), 6.0, control_period=0.01, faults=faults)
        err = np.array([np.abs(g - ref(t)).max() for g, t in zip(r.g, r.t)])
        rows[name] = {"error": float(err[200:].max()), "what": "max |g - g_d| for t >= 2 s",
                      "margin": r.min_margin, "energy": r.energy_total}

    target = np.array([6.0, 1.0, 3.0, 1.0, 2.0])
    r = gp.simulate(q0, gp.Stabilize(target, gains, d=2, abstraction="covariance"), 9.0, control_period=0.01,
                    faults=gp.Faults(dropouts=((3.0, list(range(50))),)))
    rows["dropout 25% at 3 s"] = {"error": float(np.abs(r.g[-1] - target).max()), "what": "final |g - g_target|",
                                  "jump": float(np.abs(r.g[300] - target).max()),
                                  "margin": r.min_margin, "energy": r.energy_total}
    return rows


def main(argv=None):
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)
    rows = run()
    print(f"{'run':<22} {'error':>10}  {'(what)':<28} {'min margin':>11} {'energy':>10}")
    for name, r in rows.items():
        print(f"{name:<22} {r['error']:>10.2e}  {r['what']:<28} {r['margin']:>11.4f} {r['energy']:>10.1f}")
    return rows


if __name__ == "__main__":
    main()

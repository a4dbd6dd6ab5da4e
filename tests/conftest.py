import numpy as np
import pytest

#: The 10 robots of the paper's example, sec. 4.1.
PAPER_Q0 = np.array(
    [[5, 5], [5, 4], [4, 3], [6, 7], [9, 6], [7, 8], [3, 4], [2, 7], [4, 4], [6, 9]], dtype=float
)


def random_configuration(rng, n_robots, d, *, correlation=None):
    """Random non-degenerate positions; ``correlation`` near 1 gives a long thin, tilted cloud."""
    z = rng.normal(size=(n_robots, d))
    if correlation is None:
        M = rng.normal(size=(d, d)) + 2 * np.eye(d)
    else:
        # covariance with unit variances and the given correlation between every pair of axes
        C = np.full((d, d), correlation) + (1 - correlation) * np.eye(d)
        M = np.linalg.cholesky(C).T * rng.uniform(0.5, 3.0)
    return z @ M + rng.uniform(-10, 10, size=d)


@pytest.fixture
def paper_q0():
    return PAPER_Q0.copy()


def rel(a, b):
    """Relative 2-norm difference of a from b."""
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


@pytest.fixture
def cli(capsys):
    """The command line in this process (no interpreter start-up): ``code, stdout, stderr =
    cli("plan", ...)``. The same main() as ``python -m groupplan``; a usage error's SystemExit is
    its exit code. Tests of the real entry point run it as a subprocess."""
    from groupplan.cli import main

    def run(*args):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code
        out, err = capsys.readouterr()
        return code, out, err

    return run


def pytest_xdist_auto_num_workers(config):
    """``-n auto`` (pyproject's addopts): one worker per CPU this process may run on, which on a
    shared or containerised machine can be fewer than ``os.cpu_count()`` reports."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)

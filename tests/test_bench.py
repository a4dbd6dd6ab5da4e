"""The benchmark scripts stay alive: quick runs of each, with their key figures checked."""

import subprocess
import sys

import pytest

from groupplan import bench


def test_geodesic_bench_plan_error_is_rounding_and_the_naive_one_is_not():
    """The plan's parametrisation contains the geodesic (error at IPOPT's tolerance for every K);
    interpolating g linearly between the same knots converges like 1/K^2 (K = 1 vs 5: >= 20x)."""
    rows = bench.bench_geodesic((1, 5), out=open("/dev/null", "w"))
    for ab in ("covariance", "variance"):
        mine = [r for r in rows if r["abstraction"] == ab]
        assert max(r["plan_error"] for r in mine) <= 1e-8
        assert mine[0]["linear_error"] / mine[1]["linear_error"] >= 20


@pytest.mark.slow
@pytest.mark.parametrize("which", ["law", "plan", "missions"])
def test_bench_commands_run(which):
    res = subprocess.run([sys.executable, "-m", "groupplan", "bench", which, "--quick"], capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert len(res.stdout.strip().splitlines()) >= 3
    if which == "missions":
        assert "paper_tunnel" in res.stdout and "True" in res.stdout  # tracked and every promise kept


@pytest.mark.parametrize("args, named", [
    (["law", "--repeats", "0"], "--repeats"),
    (["plan", "--sizes", "10", "1"], "--sizes"),
    (["faults", "--runs", "-3"], "--runs"),
    (["faults", "--workers", "0"], "--workers"),
    (["faults", "--missions", "paper_tunnel", "nosuch"], "nosuch"),
    (["missions", "nosuch"], "nosuch"),
    (["nosuch"], "which"),
    # these ran out of memory (exit 4), ran on for minutes, or ran a whole campaign first
    (["law", "--large", "1000000000000"], "--large"),
    (["plan", "--sizes", "100000000000"], "--sizes"),
    (["law", "--quick", "--large", "5"], "--large: not with --quick"),  # --large was silently ignored
    (["faults", "--quick", "--csv", "/proc/nosuch/rows.csv"], "cannot write there"),
    (["faults", "--quick", "--csv", "/tmp"], "is a directory"),
])
def test_bad_bench_arguments_are_one_line_and_exit_2(args, named, cli):
    """Refused before anything runs (no cluster started, no mission planned): one line on stderr
    naming the argument, exit 2, no traceback."""
    code, out, err = cli("bench", *args)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and named in lines[0] and "Traceback" not in err


def test_usage_errors_of_the_main_command_are_one_line():
    res = subprocess.run([sys.executable, "-m", "groupplan", "plan", "problems/paper_tunnel.toml", "--out", "x",
                          "--intervals", "many"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1 and "--intervals" in res.stderr

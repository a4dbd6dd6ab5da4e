"""Campaigns on Dask: a LocalCluster of 2 workers runs a small seeded batch, the rows come back in
order, and any row replays alone to the same figures."""

import math

import numpy as np
import pytest

import groupplan as gp


def batch():
    # no wall-clock deadline: a re-planning row then replays to the same figures on any machine
    return [gp.campaign.Run("paper_tunnel", seed=s, faults={"lost": 0.3}, replan=r, label=f"{s}/{r}",
                            deadline=math.inf if r else None) for s in (0, 1) for r in (None, 0.25)]


@pytest.mark.slow  # starts a dask LocalCluster: a few seconds
def test_a_local_cluster_of_two_workers_runs_the_batch_and_rows_replay_alone(tmp_path):
    runs = batch()
    seen = []
    rows = gp.campaign.run_all(runs, workers=2, progress=lambda done, total: seen.append((done, total)))
    assert seen == [(k, 4) for k in range(1, 5)]  # one call per finished run
    assert [r["label"] for r in rows] == [r.label for r in runs]
    assert all(r["status"] in ("optimal", "ok") for r in rows), rows
    # the same seed gives the same robots lost, whichever process ran it
    again = gp.campaign.execute(gp.campaign.Run(**rows[3]["run"]))
    assert again["energy_ratio"] == pytest.approx(rows[3]["energy_ratio"], rel=1e-12)
    assert again["target_error"] == pytest.approx(rows[3]["target_error"], abs=1e-12)
    open_loop = [r for r in rows if r["run"]["replan"] is None]
    assert all("robots" in r["broken"] for r in open_loop)  # a lost robot is a broken promise
    text = gp.campaign.table(rows)
    assert text.splitlines()[0].startswith("mission") and len(text.splitlines()) == 5
    path = gp.campaign.write_csv(rows, tmp_path / "rows.csv")
    assert path.read_text().count("\n") == 5


def test_runs_are_checked_and_sweeps_override_the_file():
    with pytest.raises(gp.InputError, match="unknown fault"):
        gp.campaign.Run("paper_tunnel", faults={"stuk": 0.2})
    with pytest.raises(gp.InputError, match="Run.seed"):
        gp.campaign.Run("paper_tunnel", seed=-1)
    with pytest.raises(gp.InputError, match="Run.detect_periods must be >= 1"):
        gp.campaign.Run("paper_tunnel", detect_periods=0)
    for bad, named in [({"faults": {"stuck": 1.5}}, r"Run.faults\['stuck'\]"), ({"faults": {"delay": 1.5}}, "delay"),
                       ({"faults": {"noise": -0.1}}, "noise"), ({"jitter": -1.0}, "Run.jitter"),
                       ({"replan": 0.0}, "Run.replan"), ({"deadline": -1.0}, "Run.deadline"),
                       ({"overrides": {"": 1}}, "Run.overrides"), ({"estimator_gain": 0.0}, "Run.estimator_gain"),
                       ({"estimator_gain": 1.5}, "Run.estimator_gain")]:
        with pytest.raises(gp.InputError, match=named):
            gp.campaign.Run("paper_tunnel", **bad)
    nested = gp.campaign.execute(gp.campaign.Run("paper_tunnel", overrides={"horizon.T.x": 1.0}))
    assert nested["status"] == "error" and "horizon.T.x" in nested["error"]  # a row, not a lost batch
    row = gp.campaign.execute(gp.campaign.Run("paper_tunnel", overrides={"horizon.T": 3.0}))
    assert row["passed"] and row["energy_ratio"] == pytest.approx(1.0, abs=1e-9)
    bad = gp.campaign.execute(gp.campaign.Run("paper_tunnel", jitter=5.0, seed=2))
    assert bad["status"] == "error" and not bad["passed"]  # a jitter that throws robots outside is reported
    same = [gp.campaign.execute(gp.campaign.Run("paper_tunnel", jitter=0.01, seed=4))["energy_ratio"] for _ in range(2)]
    assert same[0] == same[1] and np.isfinite(same[0])


def test_a_bad_scheduler_or_worker_count_is_bad_input():
    """An address that is not one was dask's "missing port number" ValueError (exit 4); a
    worker count had no bound (a LocalCluster of that many processes)."""
    run = gp.campaign.Run("paper_tunnel")
    for bad in ("garbage", "tcp://host", 8786):
        with pytest.raises(gp.InputError, match="scheduler must be a dask scheduler address like 'tcp://host:8786'"):
            gp.campaign.run_all([run], scheduler=bad)
    for bad in (0, 10**5):
        with pytest.raises(gp.InputError, match="workers must be"):
            gp.campaign.run_all([run], workers=bad)


def test_without_dask_a_campaign_says_what_to_install(monkeypatch, capsys):
    # dask is an optional extra: its absence is a one-line error naming the extra, not an internal error
    import sys

    for name in ("dask", "dask.distributed", "distributed"):
        monkeypatch.setitem(sys.modules, name, None)  # import of a None entry raises ImportError
    with pytest.raises(gp.MissingDependencyError, match=r"groupplan\[campaign\]"):
        gp.campaign.run_all(batch()[:1], workers=1)
    assert gp.campaign.run_all(batch()[:1], local=True)[0]["label"] == "0/None"  # local needs no dask
    from groupplan.cli import main

    assert main(["bench", "faults", "--missions", "paper_tunnel", "--runs", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("groupplan: ") and "pip install" in err[-1] and "internal error" not in err[-1]

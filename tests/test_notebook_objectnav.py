"""The ECL agent's notebook runs end to end at toy size (ECL_JAX_TINY=1); a file of its own so
that the two test workers share the notebooks (pytest-xdist hands out whole files)."""

from __future__ import annotations

import json
import os

from test_notebooks import ROOT, run_notebook


def test_objectnav_agent_notebook_runs(tmp_path, monkeypatch):
    """One episode of the ``ecl`` agent from the demo checkpoints in a hard house: it records
    every explorer decision (u steps apart, never a masked slot, a score exactly for the valid
    frontier slots of local mode), the discriminator's decisions (one of the N_D levels, its
    eta, accept or reject; a success ends on an accept), and the episode's end."""
    (tmp_path / "notebooks").mkdir()
    os.symlink(os.path.join(ROOT, "demo"), tmp_path / "demo")
    # Its programs (a hard house's env, maps and the agent) compile for most of its time and run
    # about 30 steps: with most XLA optimisations off they compile in about 25% less time.
    monkeypatch.setenv("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
    outputs = run_notebook("objectnav_agent.ipynb", tmp_path / "notebooks", monkeypatch)
    assert "explorer decisions" in outputs and "SPL" in outputs, outputs
    with open(tmp_path / "notebooks" / "out" / "objectnav_agent_episode.json") as f:
        record = json.load(f)
    assert record["done"] and 1 <= record["steps"] <= 40
    u = record["plan_every"]
    assert [d["t"] for d in record["explorer"]] == list(range(0, record["steps"], u))
    for d in record["explorer"]:
        assert d["mask"][d["choice"]]
        scored = [s is not None for s in d["score"]]
        assert scored == [m and not d["global_mode"] for m in d["mask"]], d
    assert record["discriminator"], "no proposal came due: the notebook shows no Recog-3D decision"
    for d in record["discriminator"]:
        assert 0 <= d["level"] < record["num_levels"] and d["accepted"] != d["rejected"]
        assert abs(d["eta"] - (0.5 + d["level"] * 0.5 / record["num_levels"])) < 1e-6
    # The agent STOPs only on an accepted proposal: a success ends on one, at the last step.
    assert not record["success"] or (record["discriminator"][-1]["accepted"]
                                     and record["discriminator"][-1]["t"] == record["steps"] - 1)

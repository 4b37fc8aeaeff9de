"""The notebooks run end to end at toy sizes (ECL_JAX_TINY=1)."""

from __future__ import annotations

import os

import nbformat
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_notebook(name: str, path, monkeypatch) -> str:
    """Executes ``notebooks/<name>`` at toy sizes with ``path`` as its working directory; returns
    the text its code cells printed."""
    monkeypatch.setenv("ECL_JAX_TINY", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(os.path.join(ROOT, "notebooks", name), as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path)}}).execute()
    return "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))


def test_quickstart_notebook_runs(tmp_path, monkeypatch):
    # Its programs (the env, the maps and FBE, one episode then a batch of four) compile for most
    # of its time and run 40 steps: most XLA optimisations off, as the ObjectNav agent's notebook.
    # Not the pretraining notebook's, which load the learning test's programs from the cache.
    monkeypatch.setenv("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
    outputs = run_notebook("quickstart.ipynb", tmp_path, monkeypatch)
    assert "SR %" in outputs and "success" in outputs
    assert os.path.exists(tmp_path / "out" / "quickstart_episode.gif")


def test_pretraining_notebook_runs(tmp_path, monkeypatch):
    """It reaches ``../experiments`` from its working directory, as from ``notebooks/``."""
    (tmp_path / "notebooks").mkdir()
    os.symlink(os.path.join(ROOT, "experiments"), tmp_path / "experiments")
    outputs = run_notebook("pretraining.ipynb", tmp_path / "notebooks", monkeypatch)
    assert "ValueError: ecl.tau_v=-1.0" in outputs, outputs
    assert "| e2cl |" in outputs and "| random_walk |" in outputs, outputs
    assert "| learned |" in outputs and "| bounce |" in outputs and "| random init |" in outputs, outputs
    run = tmp_path / "notebooks" / "out" / "pretrain"
    assert (run / "pretrain_curves.png").exists() and (run / "e2cl" / "encoders").is_dir()

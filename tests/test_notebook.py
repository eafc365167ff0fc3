"""notebooks/analysis.ipynb runs top to bottom on a tiny evaluation made here."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK = ROOT / "notebooks" / "analysis.ipynb"


def test_analysis_notebook_runs(tmp_path, monkeypatch):
    """Every cell executes on a 4-trial straight-policy evaluation plus a fake training log."""
    from torchrl.record.loggers import CSVLogger

    from deepsea_rl.evaluation import run_evaluation

    threads = torch.get_num_threads()
    try:
        run_evaluation(
            {
                "policy": "straight",
                "trials": 4,
                "env": {"max_steps": 60},
                "test": {"steps_per_100m": 60},
                "threads": 1,
                "figures": False,
            },
            tmp_path / "eval",
        )
    finally:
        torch.set_num_threads(threads)
    logger = CSVLogger(exp_name="train_run", log_dir=str(tmp_path / "run"))
    for step in range(150):
        logger.log_scalar("train/episode_return", float(step % 7), step=step)
        logger.log_scalar("train/success_rate", step / 150, step=step)

    monkeypatch.setenv("DEEPSEA_EVAL_DIR", str(tmp_path / "eval"))
    monkeypatch.setenv("DEEPSEA_RUN_DIR", str(tmp_path / "run"))
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
    )
    client.execute()
    errors = [
        o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"
    ]
    assert errors == []
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "train/episode_return" in text
    figures = {p.name for p in (tmp_path / "eval" / "notebook_figures").iterdir()}
    assert {
        "path_following.png",
        "obstacles.png",
        "multidir_fan.png",
        "training_curves.png",
    } <= figures

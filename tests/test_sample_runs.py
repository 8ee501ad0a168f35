"""The committed sample outputs are what the code produces now (regenerate them with
scripts/make_sample_runs.py after a change that moves them). The tolerance, 0.5 mm,
allows for floating-point differences between machines (an LM stopped by its
tolerance one iteration earlier), two orders below the estimates' errors."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from graphmap.cli import main

SAMPLE = Path(__file__).resolve().parents[1] / "sample_runs" / "thesis-w-pipe"


@pytest.mark.parametrize("method", ["ekf-tc-robust", "fg-batch"])
def test_sample_run_reproduces_its_committed_centreline(method, tmp_path):
    out = tmp_path / method
    assert main(["-q", "run", str(SAMPLE / "run-a-to-b"), "--method", method, "--out", str(out)]) == 0
    now = pd.read_csv(out / "centreline.csv")
    committed = pd.read_csv(SAMPLE / "compare-a-to-b" / method / "centreline.csv")
    assert list(now.columns) == list(committed.columns)
    assert len(now) == len(committed)
    np.testing.assert_allclose(now[["e", "n", "u"]].to_numpy(), committed[["e", "n", "u"]].to_numpy(), atol=5e-4)

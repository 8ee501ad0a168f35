"""Shared fixtures of the EKF tests."""

import dataclasses
from pathlib import Path

import pytest

from graphmap.sim import load_sim_config, simulate

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "thesis_w_pipe.yaml"


@pytest.fixture(scope="module")
def run():
    """The reference W pass A -> B, seed 1, without its slip."""
    cfg = load_sim_config(CONFIG)
    cfg = dataclasses.replace(cfg, odometer=dataclasses.replace(cfg.odometer, slips_s=()))
    return simulate(cfg, seed=1).forward

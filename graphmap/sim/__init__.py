"""Simulator of pipe-mapping survey passes (exact inertial physics + MEMS errors).

``simulate(load_sim_config("configs/thesis_w_pipe.yaml"), seed=1).forward`` is a
``graphmap.rundata.Run`` of the thesis's reference experiment.
"""

from graphmap.sim.config import SimConfig, SimStop, load_sim_config, parse_sim_config
from graphmap.sim.simulate import SimResult, simulate

__all__ = ["SimConfig", "SimResult", "SimStop", "load_sim_config", "parse_sim_config", "simulate"]

"""The simulator's output for a seed does not change when the simulator or the writer is
made faster (issue 20): the reference pipe, seed 1, written by ``write_run``, is byte for
byte the committed sample run (sample_runs/thesis-w-pipe/run-a-to-b and run-b-to-a), and
the fast paths equal the straightforward code they replaced."""

from pathlib import Path

import numpy as np
import pytest

from graphmap import io
from graphmap.sim import load_sim_config, simulate
from graphmap.sim.sensors import gauss_markov

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "sample_runs" / "thesis-w-pipe"
RUN_FILES = ("run.yaml", "imu.csv", "odometer.csv", "gnss.csv", "markers.csv", "truth.csv",
             "truth_trajectory.csv", "sim_truth.yaml")


@pytest.fixture(scope="module")
def reference_runs(tmp_path_factory):
    res = simulate(load_sim_config(ROOT / "configs" / "thesis_w_pipe.yaml"), seed=1)
    d = tmp_path_factory.mktemp("sim")
    return io.write_run(res.forward, d / "a"), io.write_run(res.backward, d / "b")


@pytest.mark.parametrize("name", RUN_FILES)
@pytest.mark.parametrize("which, sample", [(0, "run-a-to-b"), (1, "run-b-to-a")])
def test_reference_pipe_seed_1_is_the_committed_sample_run(reference_runs, which, sample, name):
    written = (reference_runs[which] / name).read_bytes()
    committed = (SAMPLE / sample / name).read_bytes()
    assert written == committed, (f"{sample}/{name}: simulate(thesis_w_pipe, seed=1) + write_run no longer "
                                  "reproduce the committed sample run byte for byte")


def _gauss_markov_reference(n, dt_s, sigma, tau_s, rng):
    """The recursion as it was written before issue 20 (Python loop, numpy scalar phi)."""
    phi = np.exp(-dt_s / tau_s)
    w = rng.normal(0.0, sigma * np.sqrt(1.0 - phi**2), (n, 3))
    w[0] = rng.normal(0.0, sigma, 3)
    out = np.empty((n, 3))
    for j in range(3):
        acc, col = 0.0, []
        for x in w[:, j].tolist():
            acc = phi * acc + x
            col.append(acc)
        out[:, j] = col
    return out


@pytest.mark.parametrize("n", [1, 2, 5000])
def test_gauss_markov_is_bit_identical_to_the_loop(n):
    fast = gauss_markov(n, 0.01, 0.0004, 100.0, np.random.default_rng(7))
    slow = _gauss_markov_reference(n, 0.01, 0.0004, 100.0, np.random.default_rng(7))
    assert fast.tobytes() == slow.tobytes()


def test_odometer_states_reused_only_at_the_imu_epochs():
    """With the odometer at the IMU rate its states are the IMU's; at another rate they are
    computed at the odometer's own epochs (the counts then differ, the IMU does not)."""
    cfg = load_sim_config(ROOT / "configs" / "thesis_w_pipe.yaml")
    from dataclasses import replace
    a = simulate(cfg, seed=3).forward
    b = simulate(replace(cfg, odometer_rate_hz=50.0), seed=3).forward
    assert np.array_equal(a.imu.f_b_m_per_s2, b.imu.f_b_m_per_s2)
    assert len(b.odometer.t_s) == (len(a.odometer.t_s) - 1) // 2 + 1
    # the same physical wheel distance at the common epochs, to the pulse quantisation and jitter
    assert np.max(np.abs(a.odometer.count[::2] - b.odometer.count)) <= 10

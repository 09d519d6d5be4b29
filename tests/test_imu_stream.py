"""The accelerometer of the `*-imu` rows: strict keys, and the noise and bias the stream gives it."""

import math

import numpy as np
import pytest

from wingguard.config import ScenarioError, load_scenario
from wingguard.sim.streams import generate_stream


def _scn(**imu):
    return load_scenario("paper").with_overrides(duration=30.0, **{f"imu.{k}": v for k, v in imu.items()})


def test_imu_keys_are_validated():
    with pytest.raises(ScenarioError, match="noise_density"):
        _scn(noise_density=-1.0)
    with pytest.raises(ScenarioError, match="window"):
        _scn(window=0.0)
    with pytest.raises(ScenarioError):
        _scn(bias_wobble=0.1)  # unknown key


def test_imu_noise_and_bias_enter_c_imu_as_configured_and_change_no_other_draw():
    quiet = generate_stream(_scn(noise_density=0.0, bias_std=0.0, bias_walk=0.0), 3)
    noisy = generate_stream(_scn(noise_density=3.9e-3, window=0.02, bias_std=0.0, bias_walk=0.0), 3)
    biased = generate_stream(_scn(noise_density=0.0, bias_std=0.5, bias_walk=0.0), 3)
    for s in (noisy, biased):  # the accelerometer has its own generator
        assert np.array_equal(s.z, quiet.z, equal_nan=True) and np.array_equal(s.c, quiet.c, equal_nan=True)
    fresh = np.isfinite(quiet.zu)  # with radio data c's own term is -a_W cos(theta_W - beta), cos ~ 1 in formation
    d = (noisy.c_imu - quiet.c_imu)[fresh]
    want = 3.9e-3 / math.sqrt(2 * 0.02)  # sd of the mean of white noise of that density over 20 ms
    assert np.std(d) == pytest.approx(want, rel=0.08)
    b = (biased.c_imu - quiet.c_imu)[fresh]
    assert np.ptp(b) < 0.05 * abs(b.mean())  # one bias for the run (cos(theta_W - beta) varies it by ~2%)
    assert abs(b.mean()) > 0.0

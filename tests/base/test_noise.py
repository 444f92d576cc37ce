"""The counter-based normal generator (tiltsitl/base/noise.py) against statistical facts: the sample mean and
variance inside their sampling distributions' 1e-4 quantiles, no correlation at lag 1 or between streams,
a normal distribution (Kolmogorov-Smirnov), a flat Welch power spectrum equal to density^2, and draw i a
pure function of (seed, vehicle, i). Fixed seeds: each test is deterministic, and fails if the generator
is wrong (a biased or correlated stream leaves these bounds by many standard errors)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal, stats

from tiltsitl.base import noise

N = 1 << 18


@pytest.fixture(scope="module")
def draws():
    return noise.normals(7, 3, 0, N)


def test_mean_and_variance_inside_their_sampling_bounds(draws):
    z = stats.norm.ppf(1.0 - 0.5e-4)  # two-sided 1e-4
    assert abs(draws.mean()) < z / math.sqrt(N)
    lo, hi = stats.chi2.ppf([0.5e-4, 1.0 - 0.5e-4], N - 1) / (N - 1)
    assert lo < draws.var(ddof=1) < hi


def test_no_correlation_at_lag_one_nor_between_vehicles(draws):
    bound = stats.norm.ppf(1.0 - 0.5e-4) / math.sqrt(N)   # the sample correlation of independent draws
    assert abs(np.corrcoef(draws[:-1], draws[1:])[0, 1]) < bound
    other = noise.normals(7, 4, 0, N)
    assert abs(np.corrcoef(draws, other)[0, 1]) < bound
    assert abs(np.corrcoef(draws, noise.normals(8, 3, 0, N))[0, 1]) < bound


def test_the_draws_are_normal(draws):
    assert stats.kstest(draws, "norm").pvalue > 1e-4


def test_welch_psd_of_the_sampled_noise_is_the_density_squared(draws):
    """White noise of standard deviation density * sqrt(f_s / 2) (how plant/sensors.py samples a datasheet
    density) has the one-sided PSD density^2 on [0, f_s / 2]: the mean over the bins within 1 %, every
    bin within 30 % (a bin of Welch's average over 511 half-overlapping segments scatters by about 6 %)."""
    fs, density = 1000.0, 0.0028
    f, psd = signal.welch(density * math.sqrt(fs / 2.0) * draws, fs=fs, nperseg=1024)
    inner = psd[1:-1]   # the DC and Nyquist bins of a one-sided estimate hold half the power
    assert inner.mean() == pytest.approx(density**2, rel=0.01)
    assert np.all(np.abs(inner / density**2 - 1.0) < 0.30)


def test_a_draw_depends_on_seed_vehicle_and_index_alone(draws):
    np.testing.assert_array_equal(noise.normals(7, 3, 1000, 500), draws[1000:1500])  # any start, any length
    np.testing.assert_array_equal(noise.normals(7, 3, 0, 10), draws[:10])
    assert not np.array_equal(noise.normals(7, 2, 0, 10), draws[:10])

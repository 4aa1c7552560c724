"""causticl.commands.report: the agreement statistic, reference noise from independent parts, reading
error-vs-time curves, and reference metadata, on synthetic data with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from causticl.commands import report
from causticl.imageio import write_image


def test_time_to_rmse_interpolates_a_power_law_exactly():
    c = 0.3
    prog = [{"time_s": t, "spp": 1, "rmse": c / math.sqrt(t)} for t in (0.1, 0.2, 0.4, 0.8, 1.6, 3.2)]
    target = 0.25
    assert report.time_to_rmse(prog, target) == pytest.approx((c / target) ** 2, rel=1e-12)
    assert report.time_to_rmse(prog, 10.0) == 0.1  # reached at the first sample
    assert report.time_to_rmse(prog, c / math.sqrt(3.3)) is None


def test_loglog_slope_of_a_power_law():
    prog = [{"time_s": t, "spp": 1, "rmse": 2.0 * t**-0.5} for t in (0.5, 1.0, 2.0, 4.0)]
    assert report.loglog_slope(prog) == pytest.approx(-0.5, abs=1e-12)
    assert report.loglog_slope(prog[:1]) is None


def test_combine_runs_estimates_the_merged_noise(rng):
    sigma = 0.2  # per-sample standard deviation of every pixel
    truth = rng.uniform(0.0, 1.0, (64, 64, 3))
    spps = [16, 64, 32, 48]
    runs = [truth + rng.normal(0.0, sigma / math.sqrt(n), truth.shape) for n in spps]
    mean, noise = report.combine_runs(runs, spps)
    expected_noise = sigma / math.sqrt(sum(spps))
    # The estimate averages 12,288 per-pixel variance estimates of 3 degrees of freedom each:
    # its relative standard error is about sqrt(2/3 / 12288) = 0.7 %.
    assert noise == pytest.approx(expected_noise, rel=0.05)
    actual = math.sqrt(np.mean((mean.astype(np.float64) - truth) ** 2))
    assert actual == pytest.approx(expected_noise, rel=0.05)


def test_agreement_accepts_same_expectation_and_rejects_a_shift(rng):
    base = rng.uniform(0.2, 0.8, (32, 32, 3))

    def runs(shift, k):
        return [base + shift + rng.normal(0.0, 0.05, base.shape) for _ in range(k)]

    same = report.agreement(runs(0.0, 6), runs(0.0, 6))
    assert same["agree"] and same["max_abs_z"] < same["threshold"]
    shifted = report.agreement(runs(0.0, 6), runs(0.02, 6))
    assert not shifted["agree"]
    assert shifted["mean_b"] - shifted["mean_a"] == pytest.approx(0.02, abs=0.002)


def test_reference_meta_round_trip_and_exr_fallback(tmp_path):
    exr = tmp_path / "ring.exr"
    write_image(exr, np.zeros((4, 4, 3), np.float32), metadata={"method": "sms-unbiased", "spp": 7})
    assert report.read_reference_meta(exr) == {"method": "sms-unbiased", "spp": "7"}  # from the EXR header
    meta = {"method": "sms-unbiased", "spp": 4096, "noise_rmse": np.float64(0.001)}
    report.write_reference_meta(exr, meta)
    assert report.read_reference_meta(exr) == {"method": "sms-unbiased", "spp": 4096, "noise_rmse": 0.001}
    assert report.read_reference_meta(tmp_path / "missing.exr") is None


def test_reference_methods_cover_the_builtin_still_scenes():
    from causticl.scene import load_scene, scenes

    for name in scenes():
        if load_scene(name).animation:
            continue
        method, why = report.reference_method(name)
        assert method in ("pt", "sms-unbiased") and why, name

"""The fleet soak's own figures: the RSS slope once the memory is full, and its plot."""

import numpy as np

from grasp_cell.bench.fleet_bench import _slope_per_1000
from grasp_cell.plots import plot_soak_resources


def samples(rss_of_attempts, count=200):
    return [{"wall_s": float(k), "attempts": 50 * k, "rss_mb": rss_of_attempts(50 * k), "fds": 24} for k in range(count)]


def test_a_flat_rss_has_a_slope_near_zero_and_a_leak_shows_its_rate():
    noise = np.random.default_rng(0).normal(0, 8, 200)
    flat = samples(lambda a: 530 + noise[a // 50])
    leaking = samples(lambda a: 530 + 0.004 * a + noise[a // 50])  # 4 MB per 1000 attempts
    assert abs(_slope_per_1000(flat)) < 0.5
    assert abs(_slope_per_1000(leaking) - 4.0) < 0.5
    assert _slope_per_1000(flat[:2]) is None


def test_the_soak_plot_is_written(tmp_path):
    png = plot_soak_resources(samples(lambda a: 500 + min(a, 1000) / 20), tmp_path / "soak.png", 1000, [2000, 4000])
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"

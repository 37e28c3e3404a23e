"""`grasp_cell bench`'s whole-cell section times a real cell: its figures are there and positive."""

from grasp_cell.bench.cell_speed import bench_figures


def test_cell_speed_times_a_real_cell(tmp_path):
    figure = bench_figures(attempts=6, warmup=1)["cell_grasp_attempts_per_s"]
    assert figure["value"] > 0 and figure["grasp_attempts_timed"] >= 4
    assert figure["decision_ms_median"] > 0 and figure["update_ms_median"] > 0

"""`grasp_cell bench`'s whole-cell section times a real cell: its figures are there and positive, and the sim alone,
replaying every command the cell sent from its first, reproduces the cell's outcomes and times the timed ones."""

from grasp_cell.bench.cell_speed import bench_figures


def test_cell_speed_times_a_real_cell(tmp_path):
    figures = bench_figures(attempts=6, warmup=1)
    figure = figures["cell_grasp_attempts_per_s"]
    assert figure["value"] > 0 and figure["grasp_attempts_timed"] >= 4
    assert figure["decision_ms_median"] > 0 and figure["update_ms_median"] > 0
    replayed = figures["sim_alone_on_the_cells_actions"]
    assert replayed["actions"] == figure["actions_timed"]
    reproduced, _, total = replayed["outcomes_as_in_the_cell"].split()  # "K of N"
    assert reproduced == total  # the sim alone did the cell's very work, outcome for outcome
    assert replayed["actions_per_s"] > 0 and replayed["physics_ms_per_action"] > 0

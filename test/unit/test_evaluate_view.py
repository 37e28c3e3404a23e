"""`grasp_cell evaluate --view`: the flag reaches every cell's RunSpec (so run_cell starts the viewer beside each
cell), and a parallel evaluation, whose cells are each on their own DDS domain, is refused with the reason."""

import argparse
from pathlib import Path

import pytest

from grasp_cell.evaluate.evaluate import add_arguments, main, make_cases, plan_cells


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


SCENES = Path(__file__).resolve().parents[2] / "scenes" / "adversarial"


def test_view_reaches_every_cells_run_spec(tmp_path):
    scenes = [str(SCENES / "01_bars_row3.txt"), str(SCENES / "09_bars_2x2.txt")]
    for argv in (("--clutter", "3", "--runs", "2"), ("--scene", *scenes, "--runs", "1")):
        viewed = parse(*argv, "--policy", "heuristic", "--view")
        shares = plan_cells(viewed, make_cases(viewed), tmp_path / "out", None)
        assert len(shares) >= 1 and all(share.spec.view for share in shares)
        assert {share.spec.command for share in shares} == {"grasp_cell evaluate"}  # what the viewer's lines say
        assert len({share.spec.run_dir for share in shares}) == len(shares)  # each cell its own view.rrd
        plain = parse(*argv, "--policy", "heuristic")
        assert not any(share.spec.view for share in plan_cells(plain, make_cases(plain), tmp_path / "out", None))


def test_view_with_parallel_cells_is_refused_before_any_cell_starts(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(SystemExit, match="--view shows one cell at a time: use --parallel 1"):
        main(parse("--clutter", "3", "--runs", "2", "--policy", "heuristic", "--view", "--parallel", "2",
                   "--out", str(out)))
    assert not out.exists()

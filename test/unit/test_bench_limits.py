"""`grasp_cell bench`: the limits it prints beside the figures (the cell's own section: test/system/test_bench_cell.py)."""

import pytest

from grasp_cell.bench.command import CELL_RATIO_TARGET, SECTION_NAMES, cpu_description, limits


def report(**cell):
    return {
        "machine": {"cpus": 2},
        "sim": {"sim_physics_ms_per_grasp": {"value": 100.0}, "sim_render_ms_640x480": {"value": 10.0},
                "sim_only_grasp_attempts_per_s": {"value": 9.0}},
        "heightmap": {"heightmap_fast_ms_median": 3.0},
        "policy": {"decision_ms": {"value": 60.0}, "decision_ms_automatic_threads": {"value": 37.0},
                   "update_ms": {"value": 40.0}, "update_ms_cell_threads": {"value": 50.0}},
        "transport": {"image_one_way_ms_640x480_rgb8": {"value": 2.5}},
        **({"cell": {"cell_grasp_attempts_per_s": {"value": cell["rate"], **({"actions_per_s": cell["actions"]}
                                                                            if "actions" in cell else {})}}}
           if cell else {}),
    }


def test_limits_spread_the_parts_over_the_cores_and_compare_the_cell():
    out = limits(report(rate=6.3))
    assert out["parts_ms_total"] == 200.0  # the cell's own decision threads and one learn thread's update
    assert out["limit_attempts_per_s"] == 10.0  # 2 cores / 200 ms
    assert out["critical_path_attempts_per_s"] == pytest.approx(1e3 / (150 + 5), abs=0.01)
    ratio = out["cell_ratio_to_sim_only"]
    assert {k: ratio[k] for k in ("value", "reference", "comparison", "ok")} == {
        "value": 0.7, "reference": CELL_RATIO_TARGET, "comparison": ">=", "ok": True}
    assert "sim's own attempt rate" in ratio["reference_note"]  # a target names what it compares with
    assert out["cell_ratio_to_limit"] == 0.63
    assert sum(out["share_of_parts"].values()) == pytest.approx(1.0, abs=0.01)


def test_limits_compare_the_cells_actions_with_the_chain_too():
    """Pushes are actions but no grasp attempts: the per-action ratio says how much of the chain is left apart
    from them."""
    chain = 1e3 / (150 + 5)
    out = limits(report(rate=3.0, actions=5.0))
    assert out["cell_ratio_to_critical_path"] == round(3.0 / round(chain, 2), 3)
    assert out["cell_actions_ratio_to_critical_path"] == round(5.0 / round(chain, 2), 3)
    assert "cell_actions_ratio_to_critical_path" not in limits(report(rate=3.0))


def test_limits_without_the_cell_or_a_part_say_only_what_was_measured():
    partial = report()
    del partial["heightmap"]
    out = limits(partial)
    assert out["parts_ms_per_attempt"]["heightmap_ms"] is None
    assert "limit_attempts_per_s" not in out and "cell_ratio_to_sim_only" not in out
    assert out["sim_only_grasp_attempts_per_s"] == 9.0


def test_the_cell_section_runs_last_after_its_parts():
    assert SECTION_NAMES[-1] == "cell" and {"sim", "heightmap", "policy", "transport"} <= set(SECTION_NAMES)


def test_limits_compare_the_cells_actions_with_the_sim_on_the_same_commands():
    """The sim alone replaying the cell's own commands is the reference on the same work; without it, no ratio."""
    with_replay = report(rate=3.0, actions=5.0)
    with_replay["cell"]["sim_alone_on_the_cells_actions"] = {"actions_per_s": 6.25, "actions": 100}
    ratio = limits(with_replay)["cell_actions_ratio_to_sim_on_its_actions"]
    assert {k: ratio[k] for k in ("value", "reference", "ok", "sim_actions_per_s")} == {
        "value": 0.8, "reference": CELL_RATIO_TARGET, "ok": True, "sim_actions_per_s": 6.25}
    assert limits(report(rate=3.0, actions=5.0)).get("cell_actions_ratio_to_sim_on_its_actions") is None


def test_the_machine_names_its_cpu_and_the_vector_extensions_it_has(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nmodel name\t: AMD EPYC 9B14\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16\n")
    assert cpu_description(str(cpuinfo)) == {"cpu": "AMD EPYC 9B14", "cpu_features": ["avx2", "avx512f", "avx512_bf16"]}
    assert cpu_description(str(tmp_path / "missing")) == {}

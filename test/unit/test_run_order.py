"""The order `make test` hands modules to its two workers (test/conftest.py): the longest modules first, then the
system, nodes and unit tiers, each module's tests together and in their own order."""

import re

from conftest import LONGEST_MODULES, TESTS, TIER_ORDER, run_order

REPO = TESTS.parent


def test_every_longest_module_is_a_test_module_of_the_suite():
    assert len(set(LONGEST_MODULES)) == len(LONGEST_MODULES)
    for name in LONGEST_MODULES:
        assert (TESTS / name).is_file(), f"test/conftest.py names {name}, which is not in test/"


def test_the_longest_modules_go_first_then_the_tiers_from_system_to_unit():
    modules = sorted(path for tier in TIER_ORDER for path in (TESTS / tier).glob("test_*.py"))
    ordered = sorted(modules, key=run_order)
    names = [path.relative_to(TESTS).as_posix() for path in ordered]
    assert names[:len(LONGEST_MODULES)] == list(LONGEST_MODULES)
    tiers = [name.split("/")[0] for name in names[len(LONGEST_MODULES):]]
    assert tiers == sorted(tiers, key=TIER_ORDER.index)
    assert set(tiers) == set(TIER_ORDER)


def test_make_test_keeps_the_order():
    """pytest-xdist reorders modules by their number of tests unless told not to: the system tier's long modules,
    with few tests each, would go last."""
    (command,) = [line for line in (REPO / "Makefile").read_text().splitlines() if "-m pytest" in line and " -n " in line]
    assert "--dist loadfile" in command and re.search(r"--no-loadscope-reorder\b", command), command

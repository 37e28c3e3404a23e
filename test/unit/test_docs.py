"""The documentation holds together: every relative link and anchor resolves, the README stays a front door,
and the product speaks of the product (no references outside the repository, no development vocabulary)."""

import argparse
import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), *sorted((REPO / "msgs_doc").glob("*.md"))]
# How the product must never speak of itself; built so that this file does not match its own patterns.
FORBIDDEN = [re.compile(pattern) for pattern in (
    r"\b[Ii]ssue [0-9]", r"\b[Ss]ession [0-9]", r"\bthis machine\b", r"\bthe report\b", r"DESIGN\.md", r"\.\./shared/",
)]


def product_files() -> list[Path]:
    names = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, check=True,
                           capture_output=True, text=True).stdout.split()
    return [REPO / name for name in names if (REPO / name).is_file()]


def anchors(page: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    found = set()
    for heading in re.findall(r"^#+ (.+)$", page.read_text(), re.MULTILINE):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
        found.add(slug.replace(" ", "-"))
    return found


def test_every_relative_link_and_anchor_resolves():
    broken = []
    for page in PAGES:
        for link in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"[a-z]+:", link):
                continue
            path, _, anchor = link.partition("#")
            target = (page.parent / path).resolve() if path else page
            if not target.exists():
                broken.append(f"{page.relative_to(REPO)}: {link}")
            elif anchor and target.suffix == ".md" and anchor not in anchors(target):
                broken.append(f"{page.relative_to(REPO)}: {link} (no such heading)")
            elif REPO not in target.parents and target != REPO:
                broken.append(f"{page.relative_to(REPO)}: {link} points outside the repository")
    assert broken == []


def test_the_readme_is_a_front_door():
    readme = (REPO / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    for must in ("make demo", "make test", "## The commands", "## The ROS way", "## Results", "docs/architecture.md"):
        assert must in readme, must


def test_every_option_with_a_default_names_it_in_its_help():
    """The README's promise: `grasp_cell <command> --help` lists every option with its default."""
    from grasp_cell import cli

    commands = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    silent = [f"{name} {'/'.join(action.option_strings)} (default {action.default!r})"
              for name, parser in commands.choices.items() for action in parser._actions
              if action.option_strings and not isinstance(action.default, bool)
              and action.default not in (None, argparse.SUPPRESS) and "default" not in (action.help or "")]
    assert silent == []


def test_the_product_speaks_of_the_product():
    found = []
    for path in product_files():
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue  # images, bags
        for number, line in enumerate(text.splitlines(), 1):
            if any(pattern.search(line) for pattern in FORBIDDEN):
                found.append(f"{path.relative_to(REPO)}:{number}: {line.strip()[:120]}")
    assert found == []


def _percent(metric: dict) -> str:
    if metric["mean"] is None:
        return "–"
    low, high = metric["ci95"]
    return f"{100 * metric['mean']:.1f} [{100 * low:.1f}, {100 * high:.1f}]"


def test_the_benchmark_table_shows_each_rows_own_evaluation():
    """results/benchmark/README.md's table is written by hand: each row must say what its directory's
    evaluation.json says (completion, grasp success, action efficiency), so a re-measured row cannot leave it
    stale."""
    import json
    folder = REPO / "results" / "benchmark"
    rows = re.findall(r"^\| \[([\w-]+)\]\(\1/\) \|.*\| (\d+) \| ([^|]+) \| ([^|]+) \| ([^|]+) \|$",
                      (folder / "README.md").read_text(), re.MULTILINE)
    assert len(rows) >= 9
    for name, runs, completion, success, efficiency in rows:
        evaluation = json.loads((folder / name / "evaluation.json").read_text())
        assert int(runs) == evaluation["runs"], name
        assert [completion.strip(), success.strip(), efficiency.strip()] == [
            _percent(evaluation[key]) for key in ("completion", "grasp_success", "action_efficiency")], name

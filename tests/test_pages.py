"""The generated documentation pages: equal to what their committed files give, and they follow them."""

import re
import shutil

import pytest

from rtc import pages
from rtc.bench import report


@pytest.mark.parametrize("path", list(pages.PAGES), ids=lambda p: p.name)
def test_every_generated_page_matches_its_files(path):
    """A page edited by hand, or left behind by a change of its data or of the CLI, fails here:
    `make results` rewrites them."""
    committed = path.read_text()
    if path.name == "cli.md" and f"{pages.CLI_PYTHON}{pages.python_version()} " not in committed:
        pytest.skip(
            f"the CLI page was written by another Python than {pages.python_version()}: argparse lays help out differently"
        )
    assert pages.PAGES[path]() == committed, f"{path} is stale: run `make results`"


def test_the_kinetix_page_follows_its_rows(tmp_path):
    for level in ("mjc_swimmer", "h17_unicycle"):
        shutil.copytree(pages.KINETIX_RESULTS / level, tmp_path / level)
    before = pages.kinetix_page(tmp_path)
    assert "Pooled: kinetix-mjc_swimmer" in before and "Not pooled: kinetix-h17_unicycle" in before
    csv = tmp_path / "mjc_swimmer" / "results-kinetix-cpu.csv"
    lines = csv.read_text().splitlines()
    header = lines[0].split(",")
    i_rate, i_method = header.index("solve_rate"), header.index("method")
    row = next(k for k, line in enumerate(lines) if line.split(",")[i_method] == "naive")
    cells = lines[row].split(",")
    cells[i_rate] = "0.123456"
    lines[row] = ",".join(cells)
    csv.write_text("\n".join(lines) + "\n")
    assert pages.kinetix_page(tmp_path) != before


def _row(task: str, rate: float) -> dict:
    return {"task": task, "beta": report.DEFAULT_BETA, "solve_rate": rate}


def test_only_levels_whose_spread_reaches_the_margin_rank():
    rows = [_row("tied", 0.99), _row("tied", 1.0), _row("sharp", 0.2), _row("sharp", 0.9)]
    rows.append({"task": "tied", "beta": 10.0, "solve_rate": 0.0})  # another beta is an ablation, not spread
    assert report.spreads(rows) == pytest.approx({"tied": 0.01, "sharp": 0.7})
    assert report.ranking_tasks(rows) == ("sharp",)


def test_the_api_reference_lists_every_public_module():
    names = pages.public_modules()
    assert {"rtc", "rtc.jax.sampling", "rtc.kinetix.protocol", "rtc.runtime.controller", "rtc.pages"} <= set(names)
    assert not any(part.startswith("_") for name in names for part in name.split("."))
    page = pages.api_page()
    assert all(f"::: {name}\n" in page for name in names)


def test_the_readme_is_a_landing_page_whose_links_resolve():
    readme = (pages.ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    first_block = readme.split("```")[1]
    assert "make run" in first_block and "make test" in first_block  # the two set-up commands come first
    targets = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", readme)
    assert targets and all((pages.ROOT / t).exists() for t in targets if not t.startswith("http")), targets

"""The generated documentation pages: equal to what their committed files give, and they follow them."""

import json
import re
import shutil

import numpy as np
import pytest

from rtc.bench import claims, report
from rtc.dev import pages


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


def test_the_protocol_section_sets_each_level_beside_its_paper_protocol_rows(tmp_path):
    single, paper = tmp_path / "single", tmp_path / "paper"
    shutil.copytree(pages.KINETIX_RESULTS / "mjc_swimmer", single / "mjc_swimmer")
    assert "No level has paper-protocol rows yet" in pages.protocol_section(single, paper)
    # the seeds' disagreement alone (modes --no-measure-policy), before the level's sweep exists
    (paper / "hard_lunar_lander").mkdir(parents=True)
    seeds_only = {"seeds": 3, "train_steps": None, "states": 900, "config": {}, "chunk_modes": None}
    seeds_only |= {
        "seed_disagreement": {"mean_pair_distance": 1.25, "max_pair_distance": 2.0, "sampling_std_norm": 0.5}
    }
    modes_file = f"modes-{pages.PROTOCOL_PRESET}.json"
    (paper / "hard_lunar_lander" / modes_file).write_text(json.dumps({"kinetix-hard_lunar_lander": seeds_only}))
    text = pages.protocol_section(single, paper)
    assert "No level has paper-protocol rows yet" in text
    assert "| kinetix-hard_lunar_lander | paper protocol | 3 |  | 1.250 | 0.500 | (not measured) |  |  |  |" in text
    (paper / "mjc_swimmer").mkdir(parents=True)  # the same rows, as if the paper's protocol had made them
    rows = (single / "mjc_swimmer" / "results-kinetix-cpu.csv").read_text()
    (paper / "mjc_swimmer" / f"results-{pages.PROTOCOL_PRESET}.csv").write_text(rows)
    measured = {"seeds": 3, "train_steps": 4000, "states": 900, "config": {}}
    measured |= {
        "seed_disagreement": {"mean_pair_distance": 0.4321, "max_pair_distance": 0.5, "sampling_std_norm": 0.25}
    }
    measured |= {"chunk_modes": {"mean_distance": 0.3, "median_distance": 0.2876, "gap": 0.4567}}
    modes = {"kinetix-mjc_swimmer": measured}
    (paper / "mjc_swimmer" / modes_file).write_text(json.dumps(modes))
    text = pages.protocol_section(single, paper)
    assert "Levels with both: mjc_swimmer" in text
    assert "| kinetix-mjc_swimmer (paper protocol) | rtc | -0.312 [" in text  # the committed d = 0 gap, paired
    assert "| task | s=1 | s=2 | s=3 | s=4 | s=5 | s=6 | s=7 |" in text  # the horizon sweep at d = 1
    verdicts = text.split("Claim (a), RTC >= naive")[1]
    assert re.search(r"\| kinetix-mjc_swimmer \| -0\.312 \[.*\| does not hold \|", verdicts)
    assert "| pooled, paper protocol (the levels that rank: mjc_swimmer) | -0.312 [" in verdicts
    assert "| ahead at d = none; behind at d = 0, 1, 2 | does not hold |" in verdicts  # the committed rows' signs
    assert "| kinetix-mjc_swimmer | paper protocol | 3 | 4000 | 0.432 | 0.250 | 0.288 | 0.457 |  |  |" in text
    # the README's table is the page's
    line = pages.readme_protocol_summary(single, paper)
    assert "| kinetix-mjc_swimmer | -0.312 [" in line and line.count("| does not hold |") == 4
    assert "| pooled, paper protocol (the levels that rank: mjc_swimmer) | -0.312 [" in line
    assert "no level has rows yet" in pages.readme_protocol_summary(single, tmp_path / "none")


def _row(task: str, rate: float) -> dict:
    return {"task": task, "beta": report.DEFAULT_BETA, "solve_rate": rate}


def test_only_levels_whose_spread_reaches_the_margin_rank():
    rows = [_row("tied", 0.99), _row("tied", 1.0), _row("sharp", 0.2), _row("sharp", 0.9)]
    rows.append({"task": "tied", "beta": 10.0, "solve_rate": 0.0})  # another beta is an ablation, not spread
    assert report.spreads(rows) == pytest.approx({"tied": 0.01, "sharp": 0.7})
    assert report.ranking_tasks(rows) == ("sharp",)


def test_the_api_reference_lists_every_public_module():
    names = pages.public_modules()
    assert {"rtc", "rtc.jax.sampling", "rtc.kinetix.protocol", "rtc.runtime.controller", "rtc.dev.pages"} <= set(names)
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


def _cell(task: str, method: str, d: int, outcomes: list[int]) -> dict:
    return {
        "task": task,
        "method": method,
        "d": d,
        "s": max(1, d),
        "beta": report.DEFAULT_BETA,
        "rollouts": len(outcomes),
        "outcomes": claims.outcomes_to_hex(np.array(outcomes, bool)),
        "solve_rate": float(np.mean(outcomes)),
        "acc_max": 1.0,
    }


def test_paired_gains_by_hand():
    """One task, 4 rollouts: rtc wins rollouts 0 and 3, ties 1 and 2 -> +0.5, se = std([1,0,0,1]) / 2."""
    rows = [
        _cell("t", "naive", 1, [0, 1, 0, 0]),
        _cell("t", "rtc", 1, [1, 1, 0, 1]),
        _cell("t", "naive", 2, [1, 1, 1, 1]),
    ]
    gains = report.paired_gains(rows, "rtc", "naive", ["t"])
    assert list(gains) == [1]  # d = 2 has no rtc cell: left out, not zero
    se = np.std([1, 0, 0, 1], ddof=1) / 2
    assert gains[1].mean == pytest.approx(0.5) and gains[1].high - gains[1].low == pytest.approx(
        2 * 1.959964 * se, rel=1e-4
    )
    # pooled over two tasks, each weighs the same whatever its rollouts
    rows += [_cell("u", "naive", 1, [0, 0]), _cell("u", "rtc", 1, [0, 0])]
    assert report.paired_gains(rows, "rtc", "naive", ["t", "u"])[1].mean == pytest.approx(0.25)
    table = report.paired_table(rows, "naive", ["rtc"], {"pooled": ("t", "u"), "t": ("t",)})
    assert "| t | rtc | +0.500 [" in table and "| pooled | rtc | +0.250 [" in table


@pytest.mark.parametrize("page", ["cost", "serving"])
def test_the_timing_pages_follow_their_json(tmp_path, page):
    shutil.copytree(pages.TIMING_RESULTS, tmp_path / "timing")
    make = (lambda d: pages.cost_page(d)) if page == "cost" else pages.serving_page
    before = make(tmp_path / "timing")
    name = "sampler_latency" if page == "cost" else "serve_batching"
    path = tmp_path / "timing" / f"{name}.json"
    payload = json.loads(path.read_text())
    key = "ms" if page == "cost" else "requests_per_s"
    payload["rows"][0][key] = 12345.678
    path.write_text(json.dumps(payload))
    after = make(tmp_path / "timing")
    assert after != before and "12345.68" in after
    path.unlink()
    with pytest.raises(FileNotFoundError, match=f"benchmarks/{name}.py --json"):
        make(tmp_path / "timing")


def test_the_kinetix_engine_section_follows_its_json(tmp_path):
    """The compaction table's ratios are the rows' own: all cells, and the cells without compilation."""
    timing = tmp_path / "timing"
    timing.mkdir()
    row = {"d": 1, "s": 1, "solve_rate": 0.5, "mean_length": 80.0, "max_length": 256.0, "largest_float_difference": 0.0}
    rows = [
        {**row, "method": "naive", "with_compilation": True, "whole_s": 200.0, "compact_s": 200.0, "speedup": 1.0},
        {**row, "method": "naive", "with_compilation": False, "whole_s": 150.0, "compact_s": 50.0, "speedup": 3.0},
    ]
    settings = {"level": "lvl", "rollouts": 512, "transitions": 1000}
    machine = {"processor": "cpu", "python": "3"}
    payload = {"benchmark": "engine_compaction", "command": "c", "machine": machine, "settings": settings, "rows": rows}
    assert pages._kinetix_engine_section(timing) == []  # nothing until the benchmark is committed
    (timing / "engine_compaction.json").write_text(json.dumps(payload))
    text = "\n".join(pages._kinetix_engine_section(timing))
    assert "**1.40x** with compilation, **3.00x** without" in text  # 350 / 250 and 150 / 50
    assert "expert collection" not in text
    rounds = [
        {
            "round": r,
            "transitions": 20000,
            "mean_length": 78.0,
            "max_length": 256,
            "kept_share": 0.3,
            "whole_s": w,
            "compact_s": c,
            "speedup": w / c,
        }
        for r, (w, c) in enumerate([(90.0, 30.0), (60.0, 40.0)])
    ]
    collection = {**payload, "benchmark": "collection_compaction", "settings": {"level": "lvl", "episodes": 256}}
    (timing / "collection_compaction.json").write_text(json.dumps({**collection, "rows": rounds}))
    text = "\n".join(pages._kinetix_engine_section(timing))
    assert "All rounds: **2.14x**" in text  # 150 / 70
    assert "| 0 | 20000 | 78.0 | 256 | 0.30 | 90.00 | 30.00 | 3.00x |" in text


def test_the_fleet_section_follows_the_soak_json(tmp_path):
    shutil.copytree(pages.TIMING_RESULTS, tmp_path / "timing")
    path = tmp_path / "timing" / "fleet_soak.json"
    payload = json.loads(path.read_text())
    payload["settings"]["dead"] = 7
    payload["rows"][0]["max_gap_s"] = 98.765
    payload["settings"]["phases"][0]["underruns"] = 4321
    path.write_text(json.dumps(payload))
    page = pages.serving_page(tmp_path / "timing")
    assert f"Dead controllers: 7 of {len(payload['rows'])}" in page and "| 98.77 |" in page and "| 4321 |" in page


def test_the_bench_and_demo_pages_follow_their_files(tmp_path):
    for folder, make in ((pages.BENCH_RESULTS, pages.bench_page), (pages.DEMO_RESULTS, pages.demo_page)):
        copy = tmp_path / folder.name
        shutil.copytree(folder, copy)
        before = make(copy)
        csv = next(copy.glob("*.csv"))
        csv.write_text(csv.read_text().replace("0.", "0.9", 1))
        assert make(copy) != before, folder.name
        (copy / pages.COMMANDS).unlink()
        with pytest.raises(FileNotFoundError, match="commands"):
            make(copy)


def test_the_readmes_results_table_is_generated_from_the_rows():
    readme = (pages.ROOT / "README.md").read_text()
    assert pages.readme_wanted(readme) == readme, "README.md's generated tables are stale: make results"
    assert "| rtc |" in pages.readme_block()
    from rtc.methods import METHODS

    assert all(f"| `{m}` |" in pages.methods_block() for m in METHODS)
    with pytest.raises(ValueError, match="results:start"):
        pages.readme_text("# no block", "x")


def test_the_cost_model_multiplies_the_papers_units_by_the_measured_costs():
    from rtc.kinetix.shipped import shipped_meta

    page = pages.cost_model_page()
    meta = shipped_meta("hard_lunar_lander")
    rate = meta["env_steps"] / meta["seconds"]  # one seed
    hours = 8 * 65_000_000 / rate / 3600  # the paper preset's steps for one level
    assert f"| hard_lunar_lander | {rate:.0f} | {hours:.0f} |" in page
    assert ": the median, not measured)" in page  # levels with no shipped expert are marked, not invented


def test_an_ablation_folder_reads_its_own_preset_and_modes(tmp_path):
    shutil.copytree(pages.KINETIX_RESULTS / "mjc_swimmer", tmp_path / "mjc_swimmer")
    ablation = tmp_path / "mjc_swimmer-longer"
    ablation.mkdir()
    rows = (tmp_path / "mjc_swimmer" / "results-kinetix-cpu.csv").read_text()
    (ablation / "results-kinetix-cpu-longer.csv").write_text(rows)
    modes = json.loads((tmp_path / "mjc_swimmer" / "modes-kinetix-cpu.json").read_text())
    (ablation / "modes-kinetix-cpu-longer.json").write_text(json.dumps(modes))
    protocol = tmp_path / "protocol"  # an ablation of the paper-protocol rows is read the same way
    shutil.copytree(ablation, protocol / "mjc_swimmer-paper-longer")
    text = pages.kinetix_page(tmp_path, protocol)
    assert f"## Ablation: {protocol.name}/mjc_swimmer-paper-longer" in text
    section = text.split(f"## Ablation: {tmp_path.name}/mjc_swimmer-longer")[1]
    assert (
        "(a) RTC >= naive at every d" in section
        and "| kinetix-mjc_swimmer | mjc_swimmer-longer | 1 | 4000 |" in section
    )


def test_an_ablation_folder_with_shard_files_beside_its_csv_is_refused_by_name(tmp_path):
    shutil.copytree(pages.KINETIX_RESULTS / "mjc_swimmer", tmp_path / "mjc_swimmer")
    ablation = tmp_path / "mjc_swimmer-longer"
    ablation.mkdir()
    rows = (pages.KINETIX_RESULTS / "mjc_swimmer" / "results-kinetix-cpu.csv").read_text()
    for name in ("results-kinetix-cpu.csv", "results-kinetix-cpu.shard-0-of-2.csv"):
        (ablation / name).write_text(rows)
    with pytest.raises(ValueError, match="mjc_swimmer-longer: an ablation folder holds one"):
        pages.kinetix_page(tmp_path, tmp_path / "protocol")


def test_a_level_ablation_is_set_beside_the_levels_own_rows(tmp_path):
    import csv

    shutil.copytree(pages.KINETIX_RESULTS / "mjc_swimmer", tmp_path / "mjc_swimmer")
    with open(tmp_path / "mjc_swimmer" / "results-kinetix-cpu.csv") as f:
        rows = list(csv.DictReader(f))
    naive = {(r["d"], r["s"]): r["outcomes"] for r in rows if r["method"] == "naive"}
    for r in rows:  # the ablation's RTC ties naive episode for episode
        if r["method"] == "rtc" and (r["d"], r["s"]) in naive:
            r["outcomes"], r["successes"] = naive[r["d"], r["s"]], "0"
    ablation = tmp_path / "mjc_swimmer-steps16k"
    ablation.mkdir()
    with open(ablation / "results-kinetix-cpu.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    protocol = tmp_path / "protocol"  # holds the ablation but not the level's own rows
    shutil.copytree(ablation, protocol / ablation.name)
    page = pages.kinetix_page(tmp_path, protocol)
    section = page.split(f"## Ablation: {tmp_path.name}/")[1].split("## Ablation: ")[0]
    assert f"(`{tmp_path.name}/mjc_swimmer`; the folder's name says what changed)" in section
    main_rtc = re.search(r"\| kinetix-mjc_swimmer \| rtc \| (.*) \|", section)
    ablation_rtc = re.search(r"\| kinetix-mjc_swimmer \(mjc_swimmer-steps16k\) \| rtc \| (.*) \|", section)
    assert main_rtc and ablation_rtc
    assert set(ablation_rtc.group(1).split(" | ")) == {"+0.000 [+0.000, +0.000]"}
    assert "+0.000 [+0.000, +0.000]" not in main_rtc.group(1)
    assert "Beside the level's own rows" not in page.split(f"## Ablation: {protocol.name}/")[1]


def test_a_change_made_on_several_levels_gets_the_claims_per_level_and_pooled(tmp_path):
    main, protocol = tmp_path / "main", tmp_path / "protocol"
    shutil.copytree(pages.KINETIX_RESULTS / "mjc_swimmer", main / "mjc_swimmer")
    for level in ("mjc_swimmer", "hard_lunar_lander"):
        rows = (pages.KINETIX_RESULTS / level / "results-kinetix-cpu.csv").read_text()
        (protocol / f"{level}-bigger").mkdir(parents=True)
        (protocol / f"{level}-bigger" / "results-kinetix-cpu-bigger.csv").write_text(rows)
    (protocol / "mjc_swimmer-alone").mkdir()  # a change on one level only: nothing to pool
    shutil.copy(
        pages.KINETIX_RESULTS / "mjc_swimmer" / "results-kinetix-cpu.csv",
        protocol / "mjc_swimmer-alone" / "results-kinetix-cpu-alone.csv",
    )
    page = pages.kinetix_page(main, protocol)
    assert "## The paper's claims at `alone`" not in page
    section = page.split("## The paper's claims at `bigger`, per level and pooled (protocol)")[1].split("\n## ")[0]
    table = [line for line in section.splitlines() if line.startswith("| kinetix-") or line.startswith("| pooled")]
    assert [line.split(" | ")[0] for line in table] == [
        "| kinetix-hard_lunar_lander",
        "| kinetix-mjc_swimmer",
        "| pooled (the levels that rank: hard_lunar_lander, mjc_swimmer)",
    ]
    # each level's row is its own rows' claim (a): the same table as from that level alone
    alone = pages.claim_a_table(
        pages._level_rows(protocol / "mjc_swimmer-bigger", "kinetix-cpu-bigger")[0],
        {"kinetix-mjc_swimmer": ("kinetix-mjc_swimmer",)},
    )
    assert next(line for line in alone.splitlines() if line.startswith("| kinetix-mjc_swimmer")) == table[1]
    assert table[2] != table[0] and table[2] != table[1]
    # every claim the rows can read, each level's column as that level's rows alone read it
    header = next(line for line in section.splitlines() if line.startswith("| claim |"))
    assert header == "| claim | kinetix-hard_lunar_lander | kinetix-mjc_swimmer | pooled |"
    claim_rows = [line.strip("| ").split(" | ") for line in section.splitlines() if line.startswith("| (")]
    swimmer_rows = pages._level_rows(protocol / "mjc_swimmer-bigger", "kinetix-cpu-bigger")[0]
    own = {r.claim: r.verdict for r in claims.check_all(claims.Outcomes(swimmer_rows), ["kinetix-mjc_swimmer"])}
    assert claim_rows[0][0] == "(a) RTC >= naive at every d, ahead at d >= 1"
    assert all(row[2] == own[row[0]] for row in claim_rows)
    assert all(set(row[1:]) != {claims.NOT_RUN} for row in claim_rows)  # a claim no sweep ran is left out
    assert len(claim_rows) < len(claims.CLAIMS)


def test_the_long_chunk_section_appears_with_its_rows_and_checks_the_peers_findings(tmp_path):
    """A long-chunk folder (here the H = 8 rows standing in for one) adds its tables and the
    three findings, each with a verdict; without one the page has no such section."""
    import shutil

    folder = tmp_path / "follow-ups"
    shutil.copytree(pages.FOLLOW_UPS, folder)
    for preset in pages.LONG_CHUNK_PRESETS:
        shutil.rmtree(folder / preset, ignore_errors=True)
    assert "## Long chunks" not in pages.follow_ups_page(folder)
    (folder / "long16").mkdir()
    shutil.copy(folder / "results-cpu.csv", folder / "long16" / "results-long16.csv")
    shutil.copy(folder / "experts-cpu.json", folder / "long16" / "experts-long16.json")
    (folder / "long16" / pages.COMMANDS).write_text("rtc bench --preset long16\n")
    page = pages.follow_ups_page(folder)
    assert "## Long chunks (H = 16 and 30) and the peer's findings" in page and "`rtc bench --preset long16`" in page
    for finding in ("A2C2 stays above 0.9", "lead over naive shrinks", "most robust over its trained delays"):
        line = next(line for line in page.splitlines() if finding in line)
        assert any(f"| {v} |" in line for v in ("holds", "does not hold", "inconclusive", "not run")), line
    assert "ran the same episodes" not in page  # the stand-in's RTC and naive differ at every delay
    import csv

    path = folder / "long16" / "results-long16.csv"
    with open(path) as f:
        rows = list(csv.DictReader(f))
    naive = next(r for r in rows if (r["task"], r["method"], r["d"], r["s"]) == ("obstacle", "naive", "4", "4"))
    for r in rows:
        if (r["task"], r["method"], r["d"], r["s"], r["beta"]) == ("obstacle", "rtc", "4", "4", naive["beta"]):
            r["outcomes"], r["successes"], r["solve_rate"] = naive["outcomes"], naive["successes"], naive["solve_rate"]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    assert "Naive and RTC ran the same episodes, outcome for outcome, at obstacle d = 4:" in pages.follow_ups_page(
        folder
    )


def test_kinetix_rows_with_a_follow_up_method_get_a_section_on_the_follow_ups_page(tmp_path):
    """Only a Kinetix folder whose rows have a follow-up method (here the fast suite's rows, which
    have A2C2 and training-time RTC, standing in for one) appears, with each method against naive."""
    kinetix = tmp_path / "kinetix"
    (kinetix / "mjc_swimmer-plain").mkdir(parents=True)  # the paper's methods only
    shutil.copy(
        pages.KINETIX_RESULTS / "mjc_swimmer" / "results-kinetix-cpu.csv",
        kinetix / "mjc_swimmer-plain" / "results-kinetix-cpu.csv",
    )
    assert "## On the Kinetix levels" not in pages.follow_ups_page(pages.FOLLOW_UPS, kinetix)
    (kinetix / "suite-follow-ups").mkdir()
    shutil.copy(pages.FOLLOW_UPS / "results-cpu.csv", kinetix / "suite-follow-ups" / "results-cpu.csv")
    page = pages.follow_ups_page(pages.FOLLOW_UPS, kinetix)
    section = page.split("## On the Kinetix levels")[1].split("\n## ")[0]
    assert "### kinetix/suite-follow-ups" in section and "mjc_swimmer-plain" not in section
    rows = pages._level_rows(kinetix / "suite-follow-ups", "cpu")[0]
    gains = report.paired_gains(rows, "a2c2", "naive", ("obstacle",))
    line = next(line for line in section.splitlines() if line.startswith("| obstacle | a2c2 |"))
    assert line == "| obstacle | a2c2 | " + " | ".join(str(gains[d]) for d in sorted(gains)) + " |"

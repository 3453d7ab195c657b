"""``trinav validate`` as a subprocess: the quick matrix's shape, its markdown and CSV agreeing,
what each kind of row must and must not hold, and bad arguments refused in one line."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest

TRINAV = [sys.executable, "-m", "trinav.cli"]
COLUMNS = 17


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[str], list[dict[str, str]]]:
    """(the markdown lines, the CSV rows) of one ``trinav validate --quick`` run."""
    path = tmp_path_factory.mktemp("validate") / "quick.csv"
    done = subprocess.run(
        [*TRINAV, "validate", "--quick", "--csv", str(path)],
        capture_output=True,
        text=True,
        timeout=110,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    with path.open(encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return done.stdout.splitlines(), rows


def _cells(line: str) -> list[str]:
    assert line.startswith("| ") and line.endswith(" |")
    return [c.strip() for c in line[2:-2].split(" | ")]


def _body(lines: list[str]) -> list[list[str]]:
    """The cells of the table's rows, below its header and rule."""
    return [_cells(line) for line in [x for x in lines if x.startswith("|")][2:]]


Quick = tuple[list[str], list[dict[str, str]]]


@pytest.mark.timeout(120)
def test_quick_table_has_every_row_and_column(quick: Quick) -> None:
    lines, rows = quick
    assert lines[0].startswith("trinav ") and "validate --quick" in lines[0] and "4 runs per row" in lines[0]
    table = [line for line in lines if line.startswith("|")]
    header, rule, body = _cells(table[0]), table[1], [_cells(line) for line in table[2:]]
    assert len(header) == COLUMNS and rule == "|" + "---|" * COLUMNS
    # laws white and schuler × methods paper and grubbs × faults none, step on INS 3, offset on INS 3
    assert len(body) == 12 and all(len(c) == COLUMNS for c in body)
    assert {(c[0], c[1], c[2], c[3]) for c in body} == {
        (law, "1:2:4", "0", m) for law in ("white", "schuler") for m in ("paper", "grubbs")
    }
    assert [c[4] for c in body[:3]] == ["none", "step 5x INS3", "offset 5x INS3"]
    assert len(rows) == 12 and [r["fault"] for r in rows] == [c[4] for c in body]


@pytest.mark.timeout(120)
def test_fault_rows_have_a_delay_and_no_fault_rows_none(quick: Quick) -> None:
    lines, rows = quick
    body = _body(lines)
    head = _cells(next(line for line in lines if line.startswith("|")))
    col = {name: i for i, name in enumerate(head)}
    for cells, row in zip(body, rows, strict=True):
        runs = int(row["runs"])
        assert runs == 4
        if cells[4] == "none":
            for name in ("misattr. ticks %", "misattr. runs", "delay (ticks)", "detected (≤ 3 ticks)"):
                assert cells[col[name]] == "–", (cells[4], name)
            assert row["delay"] == row["detected"] == row["misattributed_run"] == ""
            continue
        detected, within = cells[col["detected (≤ 3 ticks)"]].split(" (")
        hits, total = map(int, detected.split("/"))
        assert total == runs and 0 <= int(within.rstrip(")")) <= hits <= runs
        assert float(row["detected"]) == pytest.approx(hits / runs)
        # a delay exactly when some run detected the fault, never negative
        assert (cells[col["delay (ticks)"]] == "–") == (hits == 0)
        if hits:
            assert float(row["delay"]) >= 0.0
        marked, of = map(int, cells[col["misattr. runs"]].split("/"))
        assert of == runs and 0 <= marked <= runs
        assert 0.0 <= float(row["misattributed_ticks"]) <= float(row["misattributed_run"]) <= 1.0


@pytest.mark.timeout(120)
def test_figures_are_in_range_and_the_formats_agree(quick: Quick) -> None:
    lines, rows = quick
    body = _body(lines)
    for cells, row in zip(body, rows, strict=True):
        for key in ("coverage", "coverage_lat", "coverage_lon", "coverage_hdg", "below_p", "false_marks"):
            assert 0.0 <= float(row[key]) <= 1.0, key
        assert float(row["fused_step_m"]) >= 0.0 and float(row["fused_step_ratio"]) >= 0.0
        assert float(row["fused_step_m_max"]) >= float(row["fused_step_m"])
        if row["gst_coverage"]:
            assert 0.0 <= float(row["gst_coverage"]) <= 1.0
        # the markdown shows the CSV's figures
        assert cells[7].split(" ± ")[0] == f"{float(row['coverage']):.3f}"
        assert cells[9].split(" ± ")[0] == f"{100 * float(row['false_marks']):.2f}"
        bias = cells[5].split(" ± ")[0].split("/")
        assert bias == [f"{float(row[f'bias_lat_ins{j}']):+.2f}" for j in (1, 2, 3)]


@pytest.mark.timeout(60)
def test_help_names_the_modes_and_options() -> None:
    done = subprocess.run(
        [*TRINAV, "validate", "--help"], capture_output=True, text=True, timeout=50, check=False
    )
    assert done.returncode == 0
    for option in ("--quick", "--runs", "--seed", "--format", "markdown", "csv", "docs/validation.md"):
        assert option in done.stdout, option


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "argv",
    [
        ["--faults", "step 7x INS9"],
        ["--ratios", "1:2"],
        ["--rhos", "1.5"],
        ["--runs", "1"],
        ["--format", "html"],
    ],
)
def test_bad_arguments_are_one_line_and_status_2(argv: list[str], tmp_path: Path) -> None:
    done = subprocess.run(
        [*TRINAV, "validate", "--quick", *argv],
        capture_output=True,
        text=True,
        timeout=50,
        check=False,
        cwd=tmp_path,
    )
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and done.stdout == ""
    assert len([line for line in done.stderr.splitlines() if line.startswith("trinav")]) == 1


@pytest.mark.timeout(120)
def test_white_rows_have_a_calibrated_limiting_error_and_gst(quick: Quick) -> None:
    # docs/validation.md, "Calibrated limiting error": on white errors the mean share of true
    # errors within L is P to P + 0.035 for both methods, and the GST 95 % ellipse holds the
    # fused error at least 95 % of the time (over the quick rows' 4 runs, within 3 standard errors)
    _, rows = quick
    white = [r for r in rows if r["law"] == "white" and r["fault"] == "none"]
    assert {r["method"] for r in white} == {"paper", "grubbs"}
    for r in white:
        mean, se = float(r["coverage"]), float(r["coverage_se"])
        assert mean + 3.0 * se >= 0.95 and mean - 3.0 * se <= 0.985, (r["method"], mean, se)
        gst, gse = float(r["gst_coverage"]), float(r["gst_coverage_se"])
        assert gst + 3.0 * gse >= 0.95, (r["method"], gst, gse)

"""`reproduce --quick` produces every figure and table of the paper (issue 8)."""
import csv

import pytest

from lambda_exu.cli import main

FIGURES = ["fig3_line-0.5.png", "fig3_ellipse-2.png", "fig4_errors.png",
           "fig5_replayed_movers.png", "fig6_mover_errors.png", "fig8_Q11_Q21.png",
           "fig9_load_path.png", "fig10_load_curvature.png",
           "fig11_curvature_control.png"]
TABLES = {"table1_fig4.csv": 12, "fig5_replayed_movers.csv": 12,
          "fig6_mover_errors.csv": 9, "fig11_curvature_control.csv": 9}


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["reproduce", "--quick", "--out", str(out)]) == 0
    return out


def test_every_figure_and_table(paper):
    for f in FIGURES:
        assert (paper / f).stat().st_size > 5000, f
    for name, rows in TABLES.items():
        with open(paper / name) as fh:
            assert len(list(csv.DictReader(fh))) == rows, name


def test_report_lists_claims_with_numbers(paper):
    text = (paper / "REPORT.md").read_text()
    assert "## Claims of sections 3.2 and 4.2" in text
    assert text.count("**agrees**") + text.count("**does not agree**") >= 10
    # the paper's central result holds in simulation
    assert "**agrees**: elastic feedforward (case 1) beats rigid (case 4) on line-0.5" in text
    # section 4.2: both curvature controllers help with the unknown load (issue 7)
    for cc in ("P", "LQR"):
        for what in ("reduces e_max", "reduces the overshoot at the end of the path",
                     "shortens the residual vibration"):
            assert f"**agrees**: with the 0.4 kg load, {cc} curvature control {what}" in text
    assert "## Where and why the simulation differs" in text

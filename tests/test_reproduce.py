"""`reproduce --quick` produces every figure and table of the paper (issue 8)."""
import csv
import re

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


def test_one_seed_shows_no_spread(paper):
    """--quick runs one seed: the Table 1 rows give no standard deviation (it was
    "+- 0.000", which reads as no scatter), and the header does not promise one."""
    text = (paper / "REPORT.md").read_text()
    assert "Seeds per figure: 1." in text and "standard deviation over the" not in text
    rows = [ln for ln in text.split("## Table 1 cases")[1].split("\n## ")[0].splitlines()
            if ln.startswith("| line") or ln.startswith("| ellipse")]
    assert rows and not any("+-" in ln for ln in rows)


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


def test_claims_rechecked_under_model_error(paper):
    """The section re-evaluates every claim on the stated perturbed plant: its numbers
    are the perturbed runs' (the 5 % stiffer link moves case 1's ideal e_max on line-0.5
    from 0.087 to 0.77 mm, tests/test_model_error.py), not copies of the exact ones."""
    text = (paper / "REPORT.md").read_text()
    section = text.split("## Under model error")[1].split("\n## ")[0]
    assert "5 % stiffer (Young's modulus 73.5 instead of 70 GPa)" in section
    n_claims = text.split("## Claims of sections 3.2 and 4.2")[1].split("\n## ")[0] \
        .count("\n- **")
    rows = [ln for ln in section.splitlines() if ln.startswith("| ") and "agree" in ln]
    assert len(rows) == n_claims >= 20
    with open(paper / "model_error_table1_fig4.csv") as fh:
        perturbed = {(r["trajectory"], r["case"]): float(r["ideal_e_max"])
                     for r in csv.DictReader(fh)}
    with open(paper / "table1_fig4.csv") as fh:
        exact = {(r["trajectory"], r["case"]): float(r["ideal_e_max"])
                 for r in csv.DictReader(fh)}
    # measured 0.766 mm against 0.087 mm; the closed-loop tolerance of test_model_error
    assert perturbed["line-0.5", "1"] == pytest.approx(0.766e-3, abs=30e-6)
    assert exact["line-0.5", "1"] == pytest.approx(0.087e-3, abs=5e-6)


def test_beyond_the_paper_section(paper):
    """The report compares end-effector feedback with curvature control over loads,
    trajectories and the stiffer plant, with its figure embedded."""
    text = (paper / "REPORT.md").read_text()
    section = text.split("## Beyond the paper")[1].split("\n## ")[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| line") or
            ln.startswith("| ellipse")]
    # 5 loads on line-0.5 and 2 on each other path, 4 controllers, + 3 stiffer-plant rows
    # (off, EE, EE with the accelerometer)
    assert len(rows) == (5 + 2 + 2) * 4 + 3
    assert "(beyond_error.png)" in section and (paper / "beyond_error.png").stat().st_size > 5000
    with open(paper / "beyond.csv") as fh:
        table = {(r["trajectory"], r["load"], r["controller"], r["plant"]): r
                 for r in csv.DictReader(fh)}
    ee, lqr = (table["line-0.5", "0.4", c, "nominal"] for c in ("EE", "LQR"))
    assert float(ee["e_max"]) < float(lqr["e_max"])  # the section's headline
    # the stiffer plant's reading, from the quick run's one seed: the rows' difference
    found = re.search(r"Plant E x 1\.05, EE feedback minus no feedback: camera e_max "
                      r"([+-][0-9.]+) mm, ideal e_max ([+-][0-9.]+) mm \(one seed", section)
    assert found, section[-600:]
    stiff = {c: table["line-0.5", "0.0", c, "E x 1.05"] for c in ("off", "EE")}
    for k, key in ((1, "e_max"), (2, "ideal_e_max")):
        diff = float(stiff["EE"][key]) - float(stiff["off"][key])
        assert float(found[k]) == pytest.approx(1e3 * diff, abs=6e-4)  # printed to 1 um


class _Recorded(Exception):
    """Stops a job once its call of run_closed_loop is recorded."""


def test_reused_curvature_runs_are_the_runs_beyond_would_make(monkeypatch, params):
    """The reproduction hands its off / P curvature runs to "Beyond the paper": the two
    jobs call run_closed_loop with the same settings, model, plant and feedforward
    (a run is a function of those)."""
    from lambda_exu.controllers.settings import RunSettings
    from lambda_exu.experiments import beyond, paper as paper_mod

    calls = []

    def record(settings=None, /, **kw):
        calls.append(kw)
        raise _Recorded

    monkeypatch.setattr(beyond, "run_closed_loop", record)
    monkeypatch.setattr(paper_mod, "run_closed_loop", record)
    for c, label in paper_mod._SAME_AS_BEYOND.items():
        calls.clear()
        with pytest.raises(_Recorded):
            paper_mod._curvature_job(params, params, "line-0.5", 0.4, c, 2.0, 1)
        with pytest.raises(_Recorded):
            beyond._job(params, params, "line-0.5", 0.4, label, 1, False)
        runs = []
        for kw in calls:
            kw = dict(kw)
            objects = [kw.pop(k) for k in ("params", "plant", "feedforward")]
            runs.append((objects, RunSettings().replace(**kw)))
        (a, sa), (b, sb) = runs
        assert all(x is y for x, y in zip(a, b)) and sa == sb, label


def test_beyond_uses_the_runs_it_is_given(tmp_path, params):
    """Configurations given as runs are not submitted again, and their rows are the
    given runs' (a pool that records the jobs, the same stand-in result for each)."""
    from types import SimpleNamespace

    import numpy as np

    from lambda_exu.experiments import beyond
    from lambda_exu.experiments._pool import Done

    t = np.linspace(0.0, 3.0, 301)
    E = np.zeros((t.size, 2))

    def run(e_max):
        m = SimpleNamespace(e_max=e_max, end_overshoot=1e-3, e_rms=1e-4, ideal_e_max=2e-4,
                            ideal_e_rms=5e-5, estimate_e_rms=None, estimate_nees=None)
        return SimpleNamespace(metrics=m, meta={"trajectory": "line-0.5"}, t=t,
                               result=SimpleNamespace(E=E), E_desired=E)

    submitted = []

    class Recording:
        def submit(self, jobs):
            # nominal plant?, trajectory, load, label
            submitted.extend((job[1][1] is params, *job[1][2:5]) for job in jobs)
            return [Done(beyond._summary(run(9e-3), False)) for _ in jobs]

    given = {("line-0.5", 0.0, label, 0): run(e) for label, e in (("off", 1e-3), ("P", 2e-3))}
    out = beyond.beyond_the_paper(tmp_path, params, loads=(0.0,), other_trajectories=(),
                                  seeds=(0,), figure_load=0.0, pool=Recording(), runs=given)
    assert sorted(submitted) == [(False, "line-0.5", 0.0, "EE"),
                                 (False, "line-0.5", 0.0, "EE + accelerometer"),
                                 (False, "line-0.5", 0.0, "off"),
                                 (True, "line-0.5", 0.0, "EE"), (True, "line-0.5", 0.0, "LQR")]
    rows = {(r["controller"], r["plant"]): r["e_max"] for r in out["rows"]}
    assert rows["off", "nominal"] == 1e-3 and rows["P", "nominal"] == 2e-3
    assert rows["off", "E x 1.05"] == 9e-3  # another plant: run, not taken


def test_stiffer_plant_comparison_pairs_the_seeds(tmp_path, params):
    """The stiffer-plant sentence is the seed-by-seed difference of the two stiffer rows
    (EE minus off), with its standard error and 95 % interval (Student's t, two degrees
    of freedom: 4.303 standard errors), "not resolved" as the interval holds zero
    (stand-in runs whose camera e_max per seed is known)."""
    from types import SimpleNamespace

    import numpy as np

    from lambda_exu.experiments import beyond
    from lambda_exu.experiments._pool import Done

    t = np.linspace(0.0, 3.0, 301)
    E = np.zeros((t.size, 2))
    # camera e_max of the stiffer rows by (label, seed) [m]; the nominal rows differ
    camera = {("off", 0): 1.4e-3, ("off", 1): 0.7e-3, ("off", 2): 2.0e-3,
              ("EE", 0): 1.5e-3, ("EE", 1): 0.6e-3, ("EE", 2): 2.3e-3,
              ("EE + accelerometer", 0): 1.0e-3, ("EE + accelerometer", 1): 0.4e-3,
              ("EE + accelerometer", 2): 1.5e-3}

    class Stand:
        def submit(self, jobs):
            out = []
            for _, (_, plant, _tr, _load, label, seed, _trace) in jobs:
                stiff = plant is not params
                m = SimpleNamespace(e_max=camera[label, seed] if stiff else 5e-3,
                                    end_overshoot=1e-3, e_rms=1e-4,
                                    ideal_e_max={"EE": 0.67e-3, "off": 0.77e-3}.get(
                                        label, 0.4e-3) if stiff else 1e-3,
                                    ideal_e_rms=5e-5, estimate_e_rms=None,
                                    estimate_nees=None)
                run = SimpleNamespace(metrics=m, meta={"trajectory": "line-0.5"}, t=t,
                                      result=SimpleNamespace(E=E), E_desired=E)
                out.append(Done(beyond._summary(run, False)))
            return out

    res = beyond.beyond_the_paper(tmp_path, params, loads=(0.0,), other_trajectories=(),
                                  seeds=(0, 1, 2), figure_load=0.0, pool=Stand())
    d = np.array([0.1e-3, -0.1e-3, 0.3e-3])  # EE - off, seed by seed
    mean, se = res["stiffer"]["e_max"]
    assert mean == pytest.approx(d.mean(), rel=1e-12)
    assert se == pytest.approx(d.std(ddof=1) / np.sqrt(3), rel=1e-12)
    assert res["stiffer"]["ideal_e_max"][0] == pytest.approx(-0.1e-3, rel=1e-12)
    lines = beyond.beyond_section(res).lines
    text = lines[-3]
    # se = 0.2 / sqrt(3) mm, times 4.303
    assert "EE feedback minus no feedback" in text
    assert "camera e_max +0.100 +- 0.5 mm (95 % confidence over 3 seeds" in text
    assert "does not resolve it" in text and "ideal e_max -0.100 +- 0 mm" in text
    # with the accelerometer: -0.4, -0.3, -0.5 mm, se 0.1 / sqrt(3) mm: 0.25 mm at 95 %
    mean, se = res["stiffer_accelerometer"]["e_max"]
    assert mean == pytest.approx(-0.4e-3, rel=1e-12)
    text = lines[-1]
    assert text.startswith("Plant E x 1.05, EE feedback with the accelerometer at E minus")
    assert "camera e_max -0.400 +- 0.25 mm" in text
    assert "resolves it: lower with EE feedback with the accelerometer at E" in text


@pytest.mark.parametrize("seeds, diff, reading", [
    (3, -0.44e-3, "resolves it: lower with EE feedback"),
    (3, 0.44e-3, "resolves it: higher with EE feedback"),
    (3, -0.42e-3, "does not resolve it with 3 seeds"),  # 4.303 se at 3 seeds
    (30, -0.21e-3, "resolves it: lower"),  # 2.045 se at 30
    (30, -0.20e-3, "does not resolve it with 30 seeds"),
    (1, -0.3e-3, "one seed, no confidence interval")])
def test_stiffer_plant_verdict(seeds, diff, reading):
    """Resolved outside the 95 % interval of Student's t either way, not inside it
    (standard error 0.1 mm)."""
    from lambda_exu.experiments.beyond import stiffer_sentence

    se = 0.1e-3 if seeds > 1 else float("nan")
    text = stiffer_sentence({"seeds": seeds, "e_max": (diff, se),
                             "ideal_e_max": (-0.1e-3, se)}, 1.05)
    assert reading in text


def test_stiffer_plant_comparison_without_a_failed_run():
    from lambda_exu.experiments.beyond import stiffer_sentence

    assert stiffer_sentence(None, 1.05) == \
        "Stiffer plant, EE feedback: a run failed, no comparison."


def test_figure_links_are_relative_to_the_report(tmp_path, monkeypatch):
    """A relative output folder: the figures are written as out / name, relative to the
    working directory, and the report beside them links them by name."""
    from pathlib import Path

    from lambda_exu.experiments.paper import figure_markdown

    monkeypatch.chdir(tmp_path)
    out = Path("repro")
    for image in (out / "fig3.png", "fig3.png", (tmp_path / out / "fig3.png")):
        assert figure_markdown(out, image, "c")[1] == "![c](fig3.png)", image
    assert figure_markdown(tmp_path / out, "sub/f.png", "c")[1] == "![c](sub/f.png)"


def test_a_single_worker_runs_each_job_when_its_result_is_asked_for():
    """With workers = 1 every job ran at submission, so the progress bars over the
    results finished at once after a silent wait."""
    from lambda_exu.experiments._pool import Pool

    ran = []
    futures = Pool(1).submit([(ran.append, (k,)) for k in range(3)])
    assert ran == []
    assert futures[1].result() is None and ran == [1]
    assert [f.result() for f in futures] == [None] * 3 and ran == [1, 0, 2]  # each once
    calls = []

    def fails():
        calls.append(1)
        raise ValueError("no")

    (future,) = Pool(1).submit([(fails, ())])
    for _ in range(2):  # the same error again, not a second run
        with pytest.raises(ValueError, match="no"):
            future.result()
    assert calls == [1]

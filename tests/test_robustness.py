"""Robustness studies (issue 13): perturbation spec, seeded sampling, percentiles and
tornado on a synthetic runner, feedforward once per model, failures, resume."""
import csv
import json
import os
import statistics
from pathlib import Path

import numpy as np
import pytest

from lambda_exu.experiments.robustness import (PERTURBATIONS, draw, parse_robustness,
                                               run_robustness)
from lambda_exu.experiments.sweep import SweepSpecError
from lambda_exu.models.parameters import ManipulatorParameters

ROOT = Path(__file__).resolve().parents[1]
NOMINAL = ManipulatorParameters()


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LAMBDA_EXU_CACHE", str(tmp_path_factory.getbasetemp() / "ffcache"))


def _spec(out, samples=40, oat=0.05, **extra):
    spec = {"robustness": {"out": str(out), "samples": samples, "seed": 7, "oat": oat},
            "grid": {"case": [1, 4]},
            "perturb": {"youngs_modulus": {"relative": 0.05},
                        "density": {"distribution": "uniform", "relative": 0.1},
                        "friction": {"relative": 0.2}}}
    spec.update(extra)
    return spec


def _synthetic(settings):
    """e_max linear in the plant's relative errors, 3x as sensitive to stiffness as to
    density, none to friction, plus a term in the friction error squared (smallest at
    the nominal plant, as a matched feedforward is) too small to change that order;
    case 4 doubles it. Sample 5 fails."""
    if settings.get("sample") == int(os.environ.get("LX_TEST_FAIL_SAMPLE", "-1")):
        raise ValueError("sample fails")
    dE = settings.get("plant.long_link.youngs_modulus", 70e9) / 70e9 - 1
    drho = settings.get("plant.long_link.density", 2700.0) / 2700.0 - 1
    dF = settings.get("plant.friction.coulomb", 10.0) / 10.0 - 1
    k = 2.0 if settings["case"] == 4 else 1.0
    e = k * (1e-3 + 3e-3 * dE + 1e-3 * drho + 4e-3 * dF**2)
    return {m: e for m in ("e_rms", "e_max", "end_overshoot", "mover_e_rms_1",
                           "mover_e_rms_2", "mover_e_max_1", "mover_e_max_2")}


def _read(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("perturb, match", [
    ({"stifness": {"relative": 0.05}}, "unknown perturbation 'stifness'; allowed: "),
    ({"youngs_modulus": {"relative": 1.5}},
     r"perturb.youngs_modulus.relative = 1.5 is outside the allowed range \(0, 1\)"),
    ({"youngs_modulus": {"relative": "5%"}}, "relative = '5%' is outside the allowed"),
    ({"rail_offset": {"absolute": -1e-3}},
     r"perturb.rail_offset.absolute = -0.001 is outside the allowed range \(0, inf\)"),
    ({"damping": {"distribution": "lognormal", "factor": 0.5}},
     r"perturb.damping.factor = 0.5 is outside the allowed range \(1, 10\]"),
    ({"damping": {"distribution": "gauss", "relative": 0.1}},
     r"perturb.damping.distribution = 'gauss'; allowed: \['normal', 'uniform'"),
    ({"damping": {"relative": 0.1, "absolute": 1e-3}}, "needs exactly one of relative"),
    ({"friction": {"absolute": 1.0}}, "give 'relative', not 'absolute'"),
    ({"plant.rails.strok": {"relative": 0.1}}, "unknown parameter 'plant.rails.strok'"),
    ({"plant.drive.sample_time": {"relative": 0.1}},
     r"perturb.plant.drive.sample_time: a run takes drive.sample_time from the model"),
    ({}, r"no \[perturb\] entries"),
    # scaled, zero stays zero: the study ranked it, with no effect, first
    ({"load_mass": {"relative": 0.1}},
     r"^perturb.load_mass: load = 0 in every configuration, which a relative spread "
     r"leaves at 0; allowed: a configuration where it is not 0$"),
])
def test_invalid_perturbations_rejected_in_one_line(perturb, match, tmp_path):
    spec = _spec(tmp_path / "never")
    spec["perturb"] = perturb
    with pytest.raises(SweepSpecError, match=match) as err:
        run_robustness(spec, runner=_synthetic, progress=False)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("option, value, match", [
    ("samples", -1, "robustness.samples = -1 must be an integer >= 0"),
    ("oat", 1.0, r"robustness.oat = 1.0 is outside the allowed range \[0, 1\)"),
    ("seed", 1.5, "robustness.seed = 1.5 must be an integer >= 0"),
    ("sample", 3, "unknown robustness option"),
])
def test_invalid_study_options(option, value, match, tmp_path):
    spec = _spec(tmp_path / "never")
    spec["robustness"][option] = value
    with pytest.raises(SweepSpecError, match=match):
        parse_robustness(spec)


def test_every_named_perturbation_maps_to_a_parameter():
    groups = NOMINAL.to_dict()
    for name, fields in PERTURBATIONS.items():
        for f in fields:
            assert f == "load" or f.split(".")[1] in groups[f.split(".")[0]], (name, f)


def test_example_spec_parses_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rs = parse_robustness(ROOT / "examples" / "robustness_line.toml")
    assert rs.samples == 64 and len(rs.configs) == 12
    assert rs.out == ROOT / "results" / "robustness" / "line"
    sizes = {p.name: (p.distribution, p.size) for p in rs.perturbations}
    assert sizes["youngs_modulus"] == ("normal", 0.05) and sizes["friction"][1] == 0.2
    assert sizes["damping"] == ("lognormal", 2.0)


def test_seeded_sampling_is_reproducible_and_follows_the_spec(tmp_path):
    a = _read(run_robustness(_spec(tmp_path / "a", samples=400, oat=0), runner=_synthetic,
                             progress=False).samples_csv)
    b = parse_robustness(_spec(tmp_path / "b", samples=400, oat=0))
    assert draw(7, 3, "density", "uniform") == draw(b.seed, 3, "density", "uniform")
    assert draw(7, 3, "density", "uniform") != draw(8, 3, "density", "uniform")
    mc = [r for r in a if r["study"] == "mc" and r["case"] == "1"]
    dE = np.array([float(r["plant.long_link.youngs_modulus"]) for r in mc]) / 70e9 - 1
    drho = np.array([float(r["plant.long_link.density"]) for r in mc]) / 2700 - 1
    fc = np.array([float(r["plant.friction.coulomb"]) for r in mc]) / 10.0 - 1
    fs = np.array([float(r["plant.friction.static"]) for r in mc]) / 15.0 - 1
    # 400 samples: the standard deviation is within 4 of its standard errors
    # (sigma / sqrt(2 n) = 3.5 % of sigma)
    assert abs(dE.std() - 0.05) < 4 * 0.05 / np.sqrt(800)
    assert abs(drho.std() - 0.1 / np.sqrt(3)) < 4 * 0.1 / np.sqrt(3) / np.sqrt(800)
    assert np.abs(drho).max() <= 0.1  # uniform: never beyond the half-width
    np.testing.assert_allclose(fc, fs, rtol=1e-12)  # friction: one common factor
    assert abs(np.corrcoef(dE, drho)[0, 1]) < 4 / np.sqrt(400)  # independent draws
    # the same plants in both configurations (common random numbers)
    mc4 = [r for r in a if r["study"] == "mc" and r["case"] == "4"]
    assert [r["plant.long_link.density"] for r in mc4] == \
        [r["plant.long_link.density"] for r in mc]


def test_percentiles_and_tornado_on_a_synthetic_runner(tmp_path, monkeypatch):
    monkeypatch.setenv("LX_TEST_FAIL_SAMPLE", "5")
    res = run_robustness(_spec(tmp_path / "s"), runner=_synthetic, progress=False)
    rows = _read(res.samples_csv)
    assert len(rows) == 2 * (1 + 40 + 2 * 3)
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(failed) == 2 and all(r["sample"] == "5" and "sample fails" in r["error"]
                                    for r in failed)
    for case in ("1", "4"):
        label = f"case={case}"
        vals = sorted(float(r["e_max"]) for r in rows if r["case"] == case
                      and r["study"] == "mc" and r["status"] == "done")
        pct = {r["metric"]: r for r in res.percentiles if r["config"] == label}["e_max"]
        assert pct["n"] == 39 and pct["failed"] == 1
        # an independent implementation: statistics' inclusive quantiles are the
        # linear interpolation between order statistics
        q = statistics.quantiles(vals, n=100, method="inclusive")
        assert pct["P50"] == pytest.approx(statistics.median(vals), rel=1e-12)
        assert pct["P90"] == pytest.approx(q[89], rel=1e-12)
        assert pct["P99"] == pytest.approx(q[98], rel=1e-12)
        torn = [r for r in res.tornado if r["config"] == label]
        assert [r["parameter"] for r in torn][:2] == ["youngs_modulus", "density"]
        k = 2.0 if case == "4" else 1.0
        # +-5 % on E: 0.05 x 3 mm either way; on density 0.05 x 1 mm; friction none
        assert torn[0]["effect"] == pytest.approx(k * 0.15e-3, rel=1e-9)
        assert torn[1]["effect"] == pytest.approx(k * 0.05e-3, rel=1e-9)
        # friction raises e_max both ways by 4 mm x 0.05^2: third, though |plus - minus|
        # is zero
        assert torn[2]["effect"] == pytest.approx(k * 4e-3 * 0.05**2, rel=1e-6)
        assert torn[2]["plus"] == pytest.approx(torn[2]["minus"], rel=1e-9)
        assert torn[0]["plus"] > torn[0]["nominal"] > torn[0]["minus"]
    assert res.most_sensitive() == {"case=1": "youngs_modulus", "case=4": "youngs_modulus"}
    assert res.box_png.stat().st_size > 0 and res.tornado_png.stat().st_size > 0
    info = json.loads(res.summary_json.read_text())
    assert info["runs"] == {"done": 92, "failed": 2, "total": 94}


def test_rerun_completes_only_what_is_missing(tmp_path):
    out = tmp_path / "r"
    first = run_robustness(_spec(out, samples=4), runner=_synthetic, progress=False)
    assert (first.summary.done, first.summary.skipped) == (2 * (1 + 4 + 6), 0)
    before = {p.name: p.read_text() for p in (out / "cases").glob("*.json")}
    more = run_robustness(_spec(out, samples=6), runner=_synthetic, progress=False)
    assert (more.summary.done, more.summary.skipped) == (2 * 2, 2 * 11)
    for name, text in before.items():
        assert (out / "cases" / name).read_text() == text


def test_feedforward_once_per_model_and_the_plant_is_perturbed(tmp_path, monkeypatch):
    """Real closed-loop runs (case 4, rigid feedforward: no BVP) on 3 plants that differ
    in mover mass and friction: one feedforward, three different results."""
    import lambda_exu.inversion.cache as cache

    calls = []
    rigid = cache.rigid_feedforward

    def counting(params, *args, **kw):
        calls.append(params)
        return rigid(params, *args, **kw)

    monkeypatch.setattr(cache, "rigid_feedforward", counting)
    cache._computed.cache_clear()
    monkeypatch.setenv("LAMBDA_EXU_CACHE", str(tmp_path / "empty-cache"))
    spec = {"robustness": {"out": str(tmp_path / "ff"), "samples": 2, "oat": 0.0},
            "base": {"case": 4, "trajectory": "line-2"},
            "perturb": {"mover_mass": {"relative": 0.1}, "friction": {"relative": 0.2}}}
    res = run_robustness(spec, backend="serial", progress=False)
    assert res.summary.done == 3 and res.summary.failed == 0
    assert calls == [NOMINAL]  # once, from the model, never from a plant
    e = [float(r["e_max"]) for r in _read(res.samples_csv)]
    assert len(set(e)) == 3, "each plant gives its own result"


def test_cli_reports_a_bad_spec_in_one_line(tmp_path, capsys):
    from lambda_exu.cli import main

    spec = tmp_path / "bad.toml"
    spec.write_text('[robustness]\nout = "o"\n[perturb]\ndensity = {relative = 2.0}\n')
    assert main(["robustness", str(spec)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "perturb.density.relative = 2.0" in err
    assert main(["robustness", str(tmp_path / "missing.toml"), "--json"]) == 2
    out = json.loads(capsys.readouterr().out)
    assert "does not exist" in out["error"] and out["exit_code"] == 2
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def _nominal_line2(tmp_path_factory):
    from lambda_exu.experiments.sweep import run_case

    return run_case({"case": 4, "trajectory": "line-2"})["e_max"]


@pytest.mark.parametrize("name, size", [
    ("mover_mass", 0.1),
    ("rail_offset", 0.01),
    ("force_constant", 0.05),
])
def test_a_named_perturbation_reaches_the_plant(name, size, _nominal_line2):
    """The one-at-a-time plant of each kind of drive and geometry error gives another
    e_max than the nominal plant (case 4, line-2: no BVP, ~1 s a run)."""
    from lambda_exu.experiments.robustness import PERTURBATIONS, run_sample
    from lambda_exu.experiments.sweep import case_params

    model = case_params({})
    (field,) = PERTURBATIONS[name]
    group, attr = field.split(".")
    value = getattr(getattr(model, group), attr) * (1 + size)
    e = run_sample({"case": 4, "trajectory": "line-2", f"plant.{field}": value,
                    "study": "oat", "parameter": name})["e_max"]
    # 1e-9 m: far above the run's round-off (bit-identical reruns), far below the
    # effect of a 5-10 % error (um to mm)
    assert abs(e - _nominal_line2) > 1e-9


def test_progress_counts_runs_and_is_silent_with_nothing_to_do(tmp_path, capsys):
    """The study's bar said "sweep" and "case"; resumed with every sample finished it
    printed an empty "sweep: 0case" bar twice. It counts runs (a plant in a
    configuration): 2 configurations x (nominal + 2 samples + 6 one-at-a-time)."""
    out = tmp_path / "p"
    run_robustness(_spec(out, samples=2), runner=_synthetic)
    err = capsys.readouterr().err
    assert "robustness:" in err and "18/18" in err and "run/s" in err, err
    assert "sweep:" not in err and "case" not in err, err
    run_robustness(_spec(out, samples=2), runner=_synthetic)
    assert capsys.readouterr().err == ""


def test_the_figures_can_be_read(tmp_path, monkeypatch):
    """The tornado's nominal line sat on the frame when every bar went one way (the
    bars' base is a sticky edge margins do not pass); a box panel within a factor of
    two showed one tick label (0.062-0.108 mm: only 0.1)."""
    import matplotlib.pyplot as plt

    figures = []
    close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: figures.append(fig) or close(fig))
    spec = _spec(tmp_path / "f", samples=6)
    spec["perturb"] = {"friction": {"relative": 0.2}}  # raises e_max both ways
    run_robustness(spec, runner=_synthetic, progress=False)
    box, tor = figures[-2:]
    for ax in tor.axes:
        if ax.get_visible():
            nominal = ax.lines[0].get_xdata()[0]
            lo, hi = ax.get_xlim()
            assert lo < nominal - 0.05 * (hi - lo)
    ax = box.axes[0]  # e_max over 1-1.3 mm (case 1) and 2-2.6 mm (case 4)
    lo, hi = ax.get_ylim()
    box.canvas.draw()
    shown = [v for v in ax.yaxis.get_majorticklocs() if lo <= v <= hi]
    assert len(shown) >= 3, (lo, hi, shown)

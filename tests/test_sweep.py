"""Sweep driver (issues 8, 16): backends agree, resume after a kill, a killed worker
and Ctrl-C (processes and Dask), failed cases on rerun, missing and relative spec
paths, invalid specs."""
import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import pytest

from lambda_exu.cli import main as cli_main
from lambda_exu.experiments.sweep import (SweepSpecError, case_key, check_key, parse_spec,
                                         run_sweep)
from lambda_exu.storage import versions

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LAMBDA_EXU_CACHE", str(tmp_path_factory.getbasetemp() / "ffcache"))


def _spec(out):
    # rigid feedforward (case 4) on the shortest path: no BVP, each case a 3 s run (0.5 s)
    return {"sweep": {"out": str(out)}, "base": {"case": 4, "trajectory": "line-0.5"},
            "grid": {"load": [0.0, 0.3], "params.end_effector.mass": [0.25, 0.3]}}


def _metrics(out):
    return {p.name: json.loads(p.read_text())["metrics"]
            for p in sorted((out / "cases").glob("*.json"))}


def test_backends_give_identical_results(tmp_path):
    results = {}
    for backend in ("serial", "processes", "dask"):
        out = tmp_path / backend
        summary = run_sweep(_spec(out), backend=backend, workers=2, progress=False)
        assert (summary.done, summary.failed, summary.skipped) == (4, 0, 0)
        results[backend] = _metrics(out)
        assert (out / "results.csv").read_text().count("\n") == 5
    assert results["serial"] == results["processes"] == results["dask"]


def _case4_spec(tmp_path, out, loads):
    """A spec file of case 4 on line-2 over ``loads`` (rigid feedforward: no BVP)."""
    spec = tmp_path / "spec.toml"
    spec.write_text(textwrap.dedent(f"""
        [sweep]
        out = "{out}"
        [base]
        case = 4
        trajectory = "line-2"
        [grid]
        load = {loads}
    """))
    return spec


def test_killed_sweep_resumes_and_detects_corrupt_files(tmp_path):
    out = tmp_path / "kill"
    spec = _case4_spec(tmp_path, out, [0.0, 0.1, 0.2, 0.3])
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-m", "lambda_exu.cli", "sweep", str(spec),
                             "--backend", "serial", "--quiet"], env=env)
    deadline = time.time() + 300
    while time.time() < deadline and len(list((out / "cases").glob("*.json"))) < 1:
        time.sleep(0.1)
    proc.kill()
    proc.wait()
    finished = len(list((out / "cases").glob("*.json")))
    assert 1 <= finished < 4, "kill the sweep midway"
    first = {p.name: p.read_text() for p in (out / "cases").glob("*.json")}
    summary = run_sweep(spec, progress=False)
    assert summary.skipped == finished and summary.done == 4 - finished
    for name, text in first.items():  # nothing lost, nothing recomputed
        assert (out / "cases" / name).read_text() == text
    # a corrupt and a partial file are recomputed
    files = sorted((out / "cases").glob("*.json"))
    files[0].write_text("{ not json")
    files[1].write_text(json.dumps({"key": "something else", "status": "done"}))
    summary = run_sweep(spec, progress=False)
    assert (summary.done, summary.skipped) == (2, 2)
    assert not list((out / "cases").glob("*.tmp*"))


def test_failing_case_is_recorded_and_others_go_on(tmp_path):
    spec = {"sweep": {"out": str(tmp_path / "f")}, "base": {"case": 4},
            "list": [{"trajectory": "line-2"},
                     {"trajectory": "line-2", "params.drive.current_limit": 0.01}]}
    summary = run_sweep(spec, progress=False)
    assert (summary.done, summary.failed) == (1, 1)
    rec = [json.loads(p.read_text()) for p in (tmp_path / "f" / "cases").glob("*.json")]
    failed = [r for r in rec if r["status"] == "failed"][0]
    assert "exceeds the limit" in failed["error"]  # the feedforward's current check


@pytest.mark.parametrize("spec, match", [
    ({"grid": {"lod": [0.1]}}, "unknown parameter 'lod'"),
    ({"grid": {"load": []}}, "grid entry 'load' must be a non-empty list"),
    ({"grid": {"load": ["heavy"]}}, "load = 'heavy' must be a number, not str"),
    ({"grid": {"case": [5]}}, "case = 5; allowed: 1, 2, 3, 4"),
    ({"grid": {"case": [None]}}, "case = None; allowed: 1, 2, 3, 4"),  # not an object of one's own
    ({"base": {"curvature": "off"}, "grid": {"Pcc": [2.0]}},
     "Pcc = 2.0 applies to curvature control only"),
    ({"grid": {"params.rails.strok": [0.2]}}, "unknown parameter 'params.rails.strok'"),
    # the model's own value too: it ran, with load 0, as if it had been simulated
    ({"grid": {"plant.extra_load.mass": [0.4]}},
     r"plant.extra_load.mass: a run takes extra_load.mass from the model, not the plant "
     r"\(.*RunSettings.load"),
    ({"base": {"case": 1}}, "neither a \\[grid\\] nor"),
    ({"sweep": {"backend": "mpi"}, "grid": {"load": [0.0]}}, "backend = 'mpi'"),
    ({"grid": {"load": [0.0]}, "extra": {}}, "unknown section"),
    ({"grid": {"estimator.refresh_ni": [2.0]}}, "unknown parameter 'estimator.refresh_ni'"),
    ({"base": {"feedback": "ee"}, "grid": {"estimator.refresh_nis": [0.0]}},
     r"EstimatorSettings.refresh_nis = 0.0 is outside the allowed range \(0, inf\]"),
    ({"base": {"feedback": "ee"}, "grid": {"ee_design.E_error": ["1 mm"]}},
     "ee_design.E_error = '1 mm' must be a number"),
    ({"grid": {"estimator.refresh_nis": [2.0]}},
     "'estimator.<field>' applies to feedback = 'ee' or 'observe' only, not 'off'"),
    ({"base": {"feedback": "observe"}, "grid": {"ee_design.E_error": [5e-4]}},
     "'ee_design.<field>' applies to feedback = 'ee' only, not 'observe'"),
    ({"base": {"feedback": "ee", "step": 0.002}, "grid": {"estimator.relinearise": [30]}},
     "relinearise = 30 samples exceeds relinearise_max = 25 samples at the sample time "
     "0.002 s"),
])
def test_invalid_specs_rejected_before_running(spec, match, tmp_path):
    spec.setdefault("sweep", {})["out"] = str(tmp_path / "never")
    with pytest.raises(SweepSpecError, match=match):
        run_sweep(spec, progress=False)
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("name, value, match", [
    ("load", -0.1, r"load = -0.1 kg is outside the allowed range \[0, 10\]"),
    ("load", "heavy", "load = 'heavy' must be a number, not str"),
    ("params.rails.strok", 0.2, "unknown parameter 'params.rails.strok'; fields of 'rails'"),
    ("plant.long_link.youngs_modulus", "stiff", "must be a number"),
    ("plant.drive.sample_time", 1e-3, "a run takes drive.sample_time from the model"),
    ("estimator.refresh_ni", 2.0, "unknown parameter 'estimator.refresh_ni'; fields of"),
    ("ee_design.E_error", "1 mm", "ee_design.E_error = '1 mm' must be a number"),
    ("lod", 0.1, "unknown parameter 'lod'; allowed: .*'ee_design.<field>'"),
])
def test_check_key_names_the_key_and_what_is_allowed(name, value, match):
    """The public one-key check the CLI and robustness specs share with the sweep."""
    with pytest.raises(SweepSpecError, match=match):
        check_key(name, value)


@pytest.mark.parametrize("name, value", [
    ("load", 0.4), ("params.rails.stroke", 0.2), ("plant.long_link.youngs_modulus", 7e10),
    ("estimator.refresh_nis", float("inf")), ("ee_design.E_error", 5e-4),
    ("feedback", "ee")])
def test_check_key_passes_what_a_sweep_takes(name, value):
    check_key(name, value)


def test_case_key_is_stable_and_defaults_aware():
    assert case_key({"load": 0.0}) == case_key({})
    assert case_key({"load": 0.1}) != case_key({})
    # a number is keyed in its field's type: one case, one result file
    assert case_key({"load": 0}) == case_key({"load": 0.0}) == case_key({})
    assert case_key({"case": 1.0}) == case_key({"case": 1})
    assert case_key({"params.long_link.density": 2700}) == \
        case_key({"params.long_link.density": 2700.0})
    spec = '[base]\ncurvature = "p"\n[grid]\nload = [0.0, 0.1]\nPcc = [1.0, 2.0]'
    assert len(parse_spec(spec).cases) == 4
    assert case_key({"feedback": "ee", "estimator.refresh_nis": 2}) == \
        case_key({"feedback": "ee", "estimator.refresh_nis": 2.0})
    # None (the default) means 2 without an accelerometer but off with one: not alike
    assert case_key({"feedback": "ee", "estimator.refresh_nis": 2.0}) != \
        case_key({"feedback": "ee"})
    assert case_key({"feedback": "ee", "estimator.mass_walk": 0.02}) == \
        case_key({"feedback": "ee"})  # the field's default, as if not given
    # None (the default) is 10 ms, 10 samples only at the drives' 1 ms: not alike
    assert case_key({"feedback": "ee", "estimator.relinearise": 10}) != \
        case_key({"feedback": "ee"})


def test_loop_design_fields_checked_together_are_checked_with_the_case():
    """Some fields are valid only together (release_band >= hold_band, relinearise <=
    relinearise_max): a case that sets both passes, one that sets one of them alone
    is refused, naming the case."""
    both = {"feedback": "ee", "ee_design.hold_band": 2e-4, "ee_design.release_band": 3e-4,
            "estimator.relinearise": 5, "estimator.relinearise_max": 8}
    assert len(parse_spec({"list": [both]}).cases) == 1
    with pytest.raises(SweepSpecError, match=r"^sweep case 1 of 1 .*release_band = 0.00015 m is below "
                                             r"hold_band = 0.0002 m"):
        parse_spec({"list": [{"feedback": "ee", "ee_design.hold_band": 2e-4}]})


def test_loop_design_keys_reach_the_run(monkeypatch):
    """'estimator.<field>' and 'ee_design.<field>' build the run's EstimatorSettings
    and EEFeedbackDesign (the other fields at their defaults); without such keys the
    run gets neither and uses its own defaults."""
    from lambda_exu import EEFeedbackDesign, EstimatorSettings
    from lambda_exu.controllers import closed_loop
    from lambda_exu.experiments import sweep

    seen = []

    class Stop(Exception):
        pass

    def fake(st, **kw):
        seen.append(kw)
        raise Stop

    monkeypatch.setattr(closed_loop, "run_closed_loop", fake)
    case = {"feedback": "ee", "estimator.refresh_nis": float("inf"),
            "estimator.relinearise": 5, "ee_design.E_error": 5e-4}
    for settings in (case, {"feedback": "ee"}):
        with pytest.raises(Stop):
            sweep.run_case(settings)
    assert seen[0]["estimator"] == EstimatorSettings(refresh_nis=float("inf"), relinearise=5)
    assert seen[0]["ee_design"] == EEFeedbackDesign(E_error=5e-4)
    assert "estimator" not in seen[1] and "ee_design" not in seen[1]


def test_example_spec_parses(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # any working directory
    sp = parse_spec(ROOT / "examples" / "sweep_load_and_gain.toml")
    assert len(sp.cases) == 16 and sp.backend == "processes"
    assert sp.out == ROOT / "results" / "sweeps" / "load_and_gain"


def test_estimator_refresh_example_compares_the_trigger_over_heavy_loads(tmp_path,
                                                                         monkeypatch):
    monkeypatch.chdir(tmp_path)
    sp = parse_spec(ROOT / "examples" / "sweep_estimator_refresh.toml")
    runs = {(c["load"], c["estimator.refresh_nis"], c["seed"]) for c in sp.cases}
    assert runs == {(m, r, s) for m in (0.6, 0.8, 1.0) for r in (float("inf"), 2.0)
                    for s in range(3)}
    assert {c["feedback"] for c in sp.cases} == {"ee"}


def test_stiffer_plant_seeds_example_pairs_every_seed(tmp_path, monkeypatch):
    """The camera-resolution study: every seed has all four (feedback, measure) runs on
    the plant 5 % stiffer than the model's link."""
    from lambda_exu import ManipulatorParameters

    monkeypatch.chdir(tmp_path)
    sp = parse_spec(ROOT / "examples" / "sweep_stiffer_plant_seeds.toml")
    E = ManipulatorParameters().long_link.youngs_modulus
    assert {c["plant.long_link.youngs_modulus"] for c in sp.cases} == {1.05 * E}
    runs = {(c["seed"], c["feedback"], c["measure"]) for c in sp.cases}
    assert runs == {(s, f, m) for s in range(30) for f in ("off", "ee")
                    for m in ("camera", "camera-fit")}


def test_stiffer_plant_accelerometer_example_has_the_same_seeds(tmp_path, monkeypatch):
    """Its 30 runs pair seed by seed with the camera runs without feedback of the study
    above: the same plant, seeds, path and measurement, EE feedback with the
    accelerometer."""
    monkeypatch.chdir(tmp_path)
    acc = parse_spec(ROOT / "examples" / "sweep_stiffer_plant_accelerometer.toml").cases
    off = [c for c in parse_spec(ROOT / "examples" / "sweep_stiffer_plant_seeds.toml").cases
           if c["feedback"] == "off" and c["measure"] == "camera"]
    assert len(acc) == 30 and all(c["accelerometer"] and c["feedback"] == "ee" for c in acc)
    strip = ("feedback", "accelerometer")
    assert sorted(tuple(sorted((k, v) for k, v in c.items() if k not in strip))
                  for c in acc) == \
        sorted(tuple(sorted((k, v) for k, v in c.items() if k not in strip)) for c in off)


def test_relative_out_resolves_against_the_spec_folder(tmp_path, monkeypatch):
    folder = tmp_path / "studies"
    folder.mkdir()
    (folder / "s.toml").write_text('[sweep]\nout = "res/a"\n[grid]\nload = [0.0]\n')
    monkeypatch.chdir(tmp_path)
    assert parse_spec("studies/s.toml").out == folder / "res" / "a"
    assert parse_spec(folder / "s.toml").out == folder / "res" / "a"
    # TOML text and dicts have no folder: the working directory
    assert parse_spec('[sweep]\nout = "b"\n[grid]\nload = [0.0]').out == tmp_path / "b"


def test_out_folder_that_cannot_be_made(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(SweepSpecError, match=r"sweep.out = .*a_file/out': cannot create "
                                             r"the results folder \(Not a directory\)"):
        run_sweep({"sweep": {"out": str(blocker / "out")}, "grid": {"load": [0.0]}},
                  progress=False)


def test_missing_spec_file_says_so(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    with pytest.raises(SweepSpecError, match="sweep spec file .*nope.toml' does not exist"):
        parse_spec(str(missing))
    with pytest.raises(SweepSpecError, match="does not exist"):
        parse_spec(missing)
    assert cli_main(["sweep", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not exist" in err and "TOML" not in err
    assert not (tmp_path / "results").exists()


# -- a synthetic case runner: fast, and able to kill its own worker ---------------------

def _toy_runner(settings):
    """Metrics from the settings; the seed named by $LX_TEST_KILL_SEED kills its worker
    with SIGKILL, the one named by $LX_TEST_FAIL_SEED raises."""
    time.sleep(0.2)  # long enough that the other worker is mid-case at the kill
    seed = settings["seed"]
    if str(seed) == os.environ.get("LX_TEST_KILL_SEED"):
        os.kill(os.getpid(), signal.SIGKILL)
    if str(seed) == os.environ.get("LX_TEST_FAIL_SEED"):
        raise ValueError(f"seed {seed} fails")
    return {"twice": 2.0 * seed, "pid": os.getpid()}


def _toy_spec(out, n=8):
    return {"sweep": {"out": str(out)}, "grid": {"seed": list(range(n))}}


def _rows(out):
    with open(out / "results.csv") as f:
        return {int(r["seed"]): r for r in csv.DictReader(f)}


def _quick_runner(settings):
    return {"twice": 2.0 * settings.get("seed", 0)}


def test_table_has_every_list_entrys_keys_before_the_metrics(tmp_path):
    """The keys a later [[list]] entry sets (curvature, seed) came after the metrics
    and the error, where a reader of the table's first columns missed them."""
    out = tmp_path / "t"
    spec = {"sweep": {"out": str(out)}, "base": {"trajectory": "line-0.5"},
            "list": [{"case": 1}, {"case": 1, "curvature": "p", "seed": 3}]}
    run_sweep(spec, progress=False, runner=_quick_runner)
    with open(out / "results.csv") as f:
        header, *rows = list(csv.reader(f))
    assert header == ["key", "status", "trajectory", "case", "curvature", "seed", "twice",
                      "error"]
    assert [r[2:6] for r in rows] == [["line-0.5", "1", "", ""], ["line-0.5", "1", "p", "3"]]
    assert [r[6] for r in rows] == ["0.0", "6.0"]


@pytest.mark.parametrize("spec", [
    {"list": [{"load": 0}, {"load": 0.0}]},
    {"list": [{"case": 1}, {"case": 1, "load": 0.0}]},  # a default written out
    {"base": {"case": 1}, "grid": {"seed": [0, 1]}, "list": [{"seed": 1}]}])
def test_the_same_run_twice_is_refused(spec, tmp_path):
    """Filed once under its key, it was listed twice in the table and counted once."""
    spec["sweep"] = {"out": str(tmp_path / "never")}
    with pytest.raises(SweepSpecError, match=r"^sweep cases \d and \d of \d are the same "
                                             r"run once the defaults are filled in .*; "
                                             r"remove one$"):
        run_sweep(spec, progress=False, runner=_quick_runner)
    assert not (tmp_path / "never").exists()


def test_a_case_or_trajectory_of_ones_own_is_named(tmp_path):
    """A Trajectory or ControlCase object in a dict spec raised json's "Object of type
    Trajectory is not JSON serializable" from the case's hash."""
    import lambda_exu as lx

    traj = lx.line((-0.62, -0.45), (-0.72, -0.30), 0.6)
    for spec, where, kind in (({"base": {"trajectory": traj}, "grid": {"case": [1]}},
                               r"\[base\]: trajectory", "Trajectory"),
                              ({"grid": {"case": [lx.CASES[1]]}}, r"\[grid\]: case",
                               "ControlCase")):
        spec["sweep"] = {"out": str(tmp_path / "never")}
        with pytest.raises(SweepSpecError, match=rf"^{where} = {kind}\(\.\.\.\): a sweep "
                                                 r"takes a Table 1 case number and a "
                                                 r"trajectory's name"):
            run_sweep(spec, progress=False, runner=_quick_runner)


def test_killed_worker_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    out = tmp_path / "k"
    monkeypatch.setenv("LX_TEST_KILL_SEED", "3")
    s = run_sweep(_toy_spec(out), backend="processes", workers=2, progress=False,
                  runner=_toy_runner)
    assert (s.done, s.failed, s.skipped) == (7, 1, 0)
    rows = _rows(out)
    assert len(rows) == 8
    assert rows[3]["status"] == "failed" and "SIGKILL" in rows[3]["error"]
    # the case running beside it on the other worker was not touched: all others done,
    # with their own result, and the sweep went on with a fresh worker
    for seed, r in rows.items():
        if seed != 3:
            assert r["status"] == "done" and float(r["twice"]) == 2.0 * seed
    pids_before = {r["pid"] for k, r in rows.items() if k < 3}
    pids_after = {r["pid"] for k, r in rows.items() if k > 3}
    assert pids_after - pids_before, "a fresh worker took over"
    first = {p.name: p.read_text() for p in (out / "cases").glob("*.json")}
    # a plain rerun counts the recorded failure as finished; a retry completes it
    monkeypatch.delenv("LX_TEST_KILL_SEED")
    s = run_sweep(_toy_spec(out), backend="processes", progress=False, runner=_toy_runner)
    assert (s.done, s.failed, s.skipped) == (0, 0, 8)
    s = run_sweep(_toy_spec(out), backend="processes", progress=False, runner=_toy_runner,
                  retry_failed=True)
    assert (s.done, s.failed, s.skipped) == (1, 0, 7)
    rows = _rows(out)
    assert all(r["status"] == "done" for r in rows.values()) and len(rows) == 8
    for name, text in first.items():  # nothing lost, nothing recomputed
        if json.loads(text)["status"] == "done":
            assert (out / "cases" / name).read_text() == text


def test_killed_dask_worker_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    """On a LocalCluster the nanny restarts a killed worker and Dask retries the task
    ``allowed-failures`` times (3 by default: 19 s of restarts here) before giving up
    on it; the case is then recorded as failed with the worker's death, every other
    case is done, and a retry completes it. Dask gives up at once here, with one
    task per worker, so that no other case was on the dying worker (with two, Dask
    failed a case that happened to be there too)."""
    dask = pytest.importorskip("dask")
    pytest.importorskip("dask.distributed")
    out = tmp_path / "kd"
    monkeypatch.setenv("LX_TEST_KILL_SEED", "3")
    with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                          "distributed.scheduler.worker-saturation": 1.0}):
        s = run_sweep(_toy_spec(out), backend="dask", workers=2, progress=False,
                      runner=_toy_runner)
    assert (s.done, s.failed, s.skipped) == (7, 1, 0)
    rows = _rows(out)
    assert rows[3]["status"] == "failed" and "WorkerDied: KilledWorker" in rows[3]["error"]
    assert all(r["status"] == "done" and float(r["twice"]) == 2.0 * k
               for k, r in rows.items() if k != 3)
    monkeypatch.delenv("LX_TEST_KILL_SEED")  # the retry (serial: no second cluster)
    s = run_sweep(_toy_spec(out), progress=False, runner=_toy_runner, retry_failed=True,
                  backend="serial")
    assert (s.done, s.failed, s.skipped) == (1, 0, 7)


def test_resume_warns_when_finished_cases_are_of_another_version(tmp_path):
    """A rerun keeps finished cases, also those of an older lambda-exu, and says so:
    the table would mix versions."""
    out = tmp_path / "v"
    run_sweep(_toy_spec(out, 3), progress=False, runner=_toy_runner, backend="serial")
    path = sorted((out / "cases").glob("*.json"))[0]
    rec = json.loads(path.read_text())
    rec["versions"]["lambda-exu"] = "0.1.0"
    path.write_text(json.dumps(rec))
    with pytest.warns(RuntimeWarning, match="cases of lambda-exu 0.1.0 are kept"):
        s = run_sweep(_toy_spec(out, 3), progress=False, runner=_toy_runner,
                      backend="serial")
    assert s.skipped == 3
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # and none when all are of this version
        path.write_text(json.dumps({**rec, "versions": versions()}))
        run_sweep(_toy_spec(out, 3), progress=False, runner=_toy_runner, backend="serial")


def test_failed_cases_count_as_finished_on_rerun(tmp_path, monkeypatch):
    out = tmp_path / "f"
    monkeypatch.setenv("LX_TEST_FAIL_SEED", "1")
    s = run_sweep(_toy_spec(out, 3), progress=False, runner=_toy_runner)
    assert (s.done, s.failed) == (2, 1)
    s = run_sweep(_toy_spec(out, 3), progress=False, runner=_toy_runner)
    assert (s.done, s.failed, s.skipped) == (0, 0, 3)
    rows = _rows(out)  # the failure stays in the table with its error
    assert rows[1]["status"] == "failed" and rows[1]["error"] == "ValueError: seed 1 fails"
    s = run_sweep(_toy_spec(out, 3), progress=False, runner=_toy_runner,
                  retry_failed=True)
    assert (s.done, s.failed, s.skipped) == (0, 1, 2)


def test_cases_filed_under_the_old_keys_are_found(tmp_path):
    """A folder of 0.6.1 filed ``load = 0`` under the hash of the integer; a rerun finds
    that result, moves it to the key of 0.0 and computes nothing, and ``load = 0``
    beside ``load = 0.0`` in one spec is the same run (refused since 0.8.4: it was
    listed twice in the table)."""
    import hashlib

    from lambda_exu.experiments.sweep import DEFAULTS

    out = tmp_path / "old"
    spec = {"sweep": {"out": str(out)}, "list": [{"seed": 1, "load": 0}]}
    s = run_sweep(spec, progress=False, runner=_toy_runner, backend="serial")
    assert s.done == 1
    new_key = case_key({"seed": 1, "load": 0})
    old_key = hashlib.sha256(json.dumps({**DEFAULTS, "seed": 1, "load": 0},
                                        sort_keys=True).encode()).hexdigest()[:16]
    assert old_key != new_key  # the integer hashed apart
    rec = json.loads((out / "cases" / f"{new_key}.json").read_text())
    (out / "cases" / f"{new_key}.json").rename(out / "cases" / f"{old_key}.json")
    (out / "cases" / f"{old_key}.json").write_text(json.dumps({**rec, "key": old_key}))
    s = run_sweep(spec, progress=False, runner=_toy_runner, backend="serial")
    assert (s.done, s.skipped) == (0, 1)
    assert [p.stem for p in (out / "cases").glob("*.json")] == [new_key]
    both = {"sweep": {"out": str(tmp_path / "both")},
            "list": [{"seed": 2, "load": 0}, {"seed": 2, "load": 0.0}]}
    with pytest.raises(SweepSpecError, match="sweep cases 1 and 2 of 2 are the same run"):
        run_sweep(both, progress=False, runner=_toy_runner, backend="serial")


def test_summary_names_the_first_failure_also_on_rerun(tmp_path, monkeypatch):
    """The summary says which case failed and why, this run's or a recorded one, and a
    rerun that skips a recorded failure still counts it (the console script exits 1:
    the table holds a failed case)."""
    out = tmp_path / "f"
    monkeypatch.setenv("LX_TEST_FAIL_SEED", "1")
    s = run_sweep(_toy_spec(out, 3), progress=False, runner=_toy_runner)
    assert s.first_error == "{'seed': 1}: ValueError: seed 1 fails"
    assert "first failure: {'seed': 1}: ValueError: seed 1 fails" in str(s)
    s = run_sweep(_toy_spec(out, 3), progress=False, runner=_toy_runner)
    assert (s.failed, s.failed_before) == (0, 1) and s.first_error.endswith("seed 1 fails")
    assert "1 of them failed (--retry-failed reruns them)" in str(s)
    monkeypatch.delenv("LX_TEST_FAIL_SEED")
    s = run_sweep(_toy_spec(out, 3), progress=False, runner=_toy_runner, retry_failed=True)
    assert (s.done, s.failed, s.failed_before, s.first_error) == (1, 0, 0, None)


def test_rerun_with_a_recorded_failure_exits_1(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text('[sweep]\nout = "o"\n[base]\ncase = 4\ntrajectory = "line-2"\n'
                    '[grid]\nload = [0.0]\n')
    assert cli_main(["sweep", str(spec), "--quiet"]) == 0
    path = next((tmp_path / "o" / "cases").glob("*.json"))
    rec = json.loads(path.read_text())
    # a case file records the model and the plant's difference beside the settings
    assert rec["params"]["end_effector"]["mass"] > 0 and rec["plant_difference"] == {}
    path.write_text(json.dumps({**rec, "status": "failed", "error": "ControlError: x"}))
    capsys.readouterr()
    assert cli_main(["sweep", str(spec), "--quiet"]) == 1
    assert "first failure: {'case': 4, 'trajectory': 'line-2', 'load': 0.0}: " \
           "ControlError: x" in capsys.readouterr().out


@pytest.mark.parametrize("entry, match", [
    ('"params.long_link.density" = [-2700.0]',
     r"LongLink.density = -2700.0 is outside the allowed range"),
    ('"plant.long_link.density" = [nan]', r"LongLink.density = nan is outside"),
    ('t_end = [1.0]', r"t_end = 1 s ends before the evaluation window"),
    ('"plant.drive.sample_time" = [2e-3]',
     r"\[grid\]: plant.drive.sample_time: a run takes drive.sample_time from the model"),
])
def test_values_a_run_would_refuse_are_refused_when_parsing(entry, match):
    """Checked before any computing, as the other spec errors (exit 2 from the CLI)."""
    with pytest.raises(SweepSpecError, match=match):
        parse_spec(f"[grid]\n{entry}\nload = [0.0, 0.1]\n")


@pytest.mark.parametrize("backend", ["serial", "processes", "dask"])
def test_ctrl_c_stops_at_once_keeps_cases_and_resumes(tmp_path, backend):
    out = tmp_path / "c"
    spec = _case4_spec(tmp_path, out, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    proc = subprocess.Popen([sys.executable, "-m", "lambda_exu.cli", "sweep", str(spec),
                             "--backend", backend, "--workers", "2", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and len(list((out / "cases").glob("*.json"))) < 1:
        time.sleep(0.05)
    time.sleep(0.3)  # into the next case's solver
    t0 = time.time()
    proc.send_signal(signal.SIGINT)
    message = proc.stderr.readline()
    stopped = time.time() - t0
    stdout, rest = proc.communicate(timeout=30)
    exited = time.time() - t0
    stderr = message + rest
    finished = len(list((out / "cases").glob("*.json")))
    assert 1 <= finished < 6, "interrupt the sweep midway"
    # the workers are killed at once: the message comes within 0.5 s (0.01-0.2 s
    # measured, also beside three busy processes on 2 cores; Dask's graceful close
    # took 0.8-1.3 s idle and 3-3.7 s so loaded); the exit adds the interpreter's
    # teardown of the scientific stack, 0.25 s of CPU but up to 3 s of wall time at a
    # load of 8 on 2 cores, hence 6 s (before: 24 s, the running cases finished first)
    assert stopped < 0.5, f"took {stopped:.2f} s to stop"
    assert exited < 6.0, f"took {exited:.1f} s to exit"
    assert proc.returncode == 130
    assert stderr.count("\n") == 1 and "run the same command again" in stderr, stderr
    assert "Traceback" not in stderr and "SOLVER" not in stdout + stderr
    recs = [json.loads(p.read_text()) for p in (out / "cases").glob("*.json")]
    assert all(r["status"] == "done" for r in recs)  # an interrupt is not a failure
    summary = run_sweep(spec, progress=False)
    assert summary.skipped == finished and summary.done == 6 - finished


def _interrupted_dask_sweep(tmp_path, spec, patch: str) -> subprocess.CompletedProcess:
    """``lambda-exu sweep spec --backend dask`` in a script that first runs ``patch``
    (Python that sends the process its SIGINTs); asserts the one-line interrupt."""
    script = tmp_path / "interrupted.py"
    script.write_text(textwrap.dedent(patch) + textwrap.dedent(f"""
        if __name__ == "__main__":  # the workers import this file (spawn)
            from lambda_exu.cli import main
            sys.exit(main(["sweep", {str(spec)!r}, "--backend", "dask", "--quiet"]))
    """))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.count("\n") == 1 and "run the same command again" in proc.stderr, \
        proc.stderr
    return proc


def test_ctrl_c_while_the_dask_cluster_starts(tmp_path):
    """Ctrl-C while the LocalCluster's nannies start is held until the cluster is up
    (1-2 s) and then stops the sweep like any other: interrupted mid-start, the
    cluster could not close and Dask's exit-time cleanup printed a 29-line traceback
    after the message."""
    pytest.importorskip("dask.distributed")
    out = tmp_path / "c"
    spec = _case4_spec(tmp_path, out, [0.0, 0.1])
    proc = _interrupted_dask_sweep(tmp_path, spec, """
        import os, signal, sys
        import distributed
        init, fired = distributed.Nanny.__init__, []
        def interrupting(self, *args, **kwargs):  # the first nanny made, not started
            init(self, *args, **kwargs)
            if not fired:
                fired.append(os.kill(os.getpid(), signal.SIGINT))
        distributed.Nanny.__init__ = interrupting
    """)
    assert "0 of 2 cases finished" in proc.stderr
    assert not list((out / "cases").glob("*.json"))


def test_second_ctrl_c_while_the_dask_workers_close(tmp_path):
    """A second Ctrl-C as the nannies close is held too: it cancelled the closes
    half done, and Dask reaped the workers at exit with a line each (3 more lines)."""
    pytest.importorskip("dask.distributed")
    out = tmp_path / "c"
    spec = _case4_spec(tmp_path, out, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    _interrupted_dask_sweep(tmp_path, spec, f"""
        import os, signal, sys, threading, time
        from pathlib import Path
        import distributed
        close, fired = distributed.Nanny.close, []
        async def closing(self, *args, **kwargs):  # the second as the first close begins
            if not fired:
                fired.append(os.kill(os.getpid(), signal.SIGINT))
            return await close(self, *args, **kwargs)
        distributed.Nanny.close = closing
        def first():  # once a case is finished
            while not list(Path({str(out)!r}, "cases").glob("*.json")):
                time.sleep(0.05)
            os.kill(os.getpid(), signal.SIGINT)
        if __name__ == "__main__":  # not in the workers, which import this file
            threading.Thread(target=first, daemon=True).start()
    """)


def test_cases_of_one_parameter_set_stay_on_one_worker():
    """The process backend's queue: a worker keeps to its physical parameter set (its
    reduced link is cached there), a free worker takes a set nobody has, and one that
    runs out helps with the largest remaining set."""
    from lambda_exu.experiments.sweep import _GroupQueue

    todo = [(f"k{m}{i}", {"seed": i, "params.end_effector.mass": m})
            for m in (0.25, 0.3) for i in range(3)]
    todo.append(("k0", {"seed": 9, "plant.end_effector.mass": 0.25}))
    q = _GroupQueue(todo)
    g1, first = q.take(None, set())
    g2, second = q.take(None, {g1})
    assert first[1]["params.end_effector.mass"] == 0.25
    assert second[1]["params.end_effector.mass"] == 0.3 and g2 != g1
    assert [q.take(g1, {g2})[1][0] for _ in range(2)] == ["k0.251", "k0.252"]
    g3, third = q.take(g1, {g2})  # its set is done: the one nobody has (plant.*)
    assert third[0] == "k0"
    g4, stolen = q.take(g3, {g2})  # nothing free: help with the 0.3 kg set
    assert g4 == g2 and stolen[0] == "k0.31"
    assert q.take(g2, {g4})[1][0] == "k0.32" and not q


def test_a_sample_with_an_invalid_plant_is_recorded_as_failed(tmp_path):
    """Robustness samples skip the parser (their plants are drawn): one that leaves a
    parameter's range fails alone, recorded with its error, and the study goes on."""
    from lambda_exu.experiments.sweep import SweepSpec, run_case

    out = tmp_path / "r"
    bad = {"case": 4, "trajectory": "line-2", "plant.extra_load.position": 1.029}
    s = run_sweep(SweepSpec((bad, {"case": 4, "trajectory": "line-2"}), out),
                  progress=False, runner=run_case)
    assert (s.done, s.failed) == (1, 1)
    assert "ExtraLoad.position = 1.029 is outside" in s.first_error
    recs = [json.loads(p.read_text()) for p in (out / "cases").glob("*.json")]
    done = [r for r in recs if r["status"] == "done"]
    assert len(done) == 1 and done[0]["plant_difference"] == {}


def test_a_scheduler_without_the_dask_backend_is_said_to_be_ignored(tmp_path):
    spec = {"sweep": {"out": str(tmp_path / "s"), "scheduler": "tcp://x:8786"},
            "grid": {"seed": [0]}}
    with pytest.warns(RuntimeWarning, match="scheduler 'tcp://x:8786' is ignored: it "
                                            "applies to the dask backend, not 'serial'"):
        run_sweep(spec, progress=False, runner=_toy_runner, backend="serial")


@pytest.mark.parametrize("study", ["run_sweep", "run_robustness"])
def test_a_spec_of_another_type_is_named(study):
    """run_sweep(42) was os.fspath's "expected str, bytes or os.PathLike object"."""
    import lambda_exu as lx

    with pytest.raises(TypeError, match=r"spec must be a dict, TOML text or a file "
                                        r"path, not int$"):
        getattr(lx, study)(42)


@pytest.mark.parametrize("spec, where", [
    ({"base": {"load": -0.2}, "grid": {"seed": [0]}}, r"\[base\]"),
    ({"grid": {"load": [0.0, -0.2]}}, r"\[grid\]"),
    ({"list": [{"load": 0.1}, {"load": -0.2}]}, r"\[\[list\]\] entry 2")])
def test_a_bad_value_names_its_section(spec, where):
    """A value outside its range said only 'load = -0.2 kg ...', not where in the spec."""
    from lambda_exu.experiments.sweep import parse_spec

    with pytest.raises(SweepSpecError, match=rf"^{where}: load = -0\.2 kg is outside"):
        parse_spec(spec)


def test_a_list_where_a_number_belongs_reads_as_written():
    """The message shows the TOML list as the user wrote it, not as a tuple."""
    with pytest.raises(SweepSpecError, match=r"params\.rails\.stroke = \[0\.1, 0\.2\] "
                                             r"must be a number"):
        parse_spec({"grid": {"params.rails.stroke": [[0.1, 0.2]]}})

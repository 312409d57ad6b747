"""Sweep driver (issue 8): backends agree, resume after a kill, invalid specs."""
import json
import os
import subprocess
import sys
import textwrap
import time

import pytest

from lambda_exu.experiments.sweep import (SweepSpecError, case_key, parse_spec,
                                          run_sweep)


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LAMBDA_EXU_CACHE", str(tmp_path_factory.getbasetemp() / "ffcache"))


def _spec(out):
    # rigid feedforward (case 4): no BVP, each case is a ~1 s simulation
    return {"sweep": {"out": str(out)}, "base": {"case": 4, "trajectory": "line-2"},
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


def test_killed_sweep_resumes_and_detects_corrupt_files(tmp_path):
    out = tmp_path / "kill"
    spec = tmp_path / "spec.toml"
    spec.write_text(textwrap.dedent(f"""
        [sweep]
        out = "{out}"
        [base]
        case = 4
        trajectory = "line-2"
        [grid]
        load = [0.0, 0.1, 0.2, 0.3]
    """))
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
    ({"grid": {"load": ["heavy"]}}, "load = 'heavy' has the wrong type"),
    ({"grid": {"case": [5]}}, r"case = 5; allowed: \[1, 2, 3, 4\]"),
    ({"grid": {"params.rails.strok": [0.2]}}, "unknown parameter 'params.rails.strok'"),
    ({"base": {"case": 1}}, "neither a \\[grid\\] nor"),
    ({"sweep": {"backend": "mpi"}, "grid": {"load": [0.0]}}, "backend = 'mpi'"),
    ({"grid": {"load": [0.0]}, "extra": {}}, "unknown section"),
])
def test_invalid_specs_rejected_before_running(spec, match, tmp_path):
    spec.setdefault("sweep", {})["out"] = str(tmp_path / "never")
    with pytest.raises(SweepSpecError, match=match):
        run_sweep(spec, progress=False)
    assert not (tmp_path / "never").exists()


def test_case_key_is_stable_and_defaults_aware():
    assert case_key({"load": 0.0}) == case_key({})
    assert case_key({"load": 0.1}) != case_key({})
    assert len(parse_spec("[grid]\nload = [0.0, 0.1]\nPcc = [1.0, 2.0]").cases) == 4


def test_example_spec_parses():
    sp = parse_spec("examples/sweep_load_and_gain.toml")
    assert len(sp.cases) == 16 and sp.backend == "processes"

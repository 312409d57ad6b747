"""Every expected failure of the console script: the documented exit code, one line
naming the value, no traceback, no partial file. The console script's ``main`` runs in
this process (an exception it lets through fails the test, as a traceback would); one
test runs the installed entry point as a subprocess."""
import contextlib
import io
import json
import os
import subprocess
import sys
import textwrap
from types import SimpleNamespace

import numpy as np
import pytest

import lambda_exu as lx
from lambda_exu.inversion import cache


def run_cli(*args, cwd=None):
    from lambda_exu.cli import main

    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(list(args))
    finally:
        os.chdir(here)
    return SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue())


def run_console_script(*args):
    return subprocess.run([sys.executable, "-m", "lambda_exu", *args], capture_output=True,
                          text=True, timeout=600)


def one_line_error(r, code, *fragments):
    assert r.returncode == code, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def files(tmp_path):
    paths = {}
    for name, text in {"list": "[1, 2]", "int_group": '{"rails": 3}',
                       "string": '{"rails": {"stroke": "abc"}}', "bad_json": "{nope",
                       "range": '{"rails": {"stroke": -1}}'}.items():
        paths[name] = tmp_path / f"{name}.json"
        paths[name].write_text(text)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    paths["blocked"] = blocker / "out"
    return paths


@pytest.mark.parametrize("name,fragments", [
    ("missing", ["cannot read --params file", "No such file"]),
    ("list", ["parameters must be a table of groups", "not list"]),
    ("int_group", ["parameter group 'rails' must be a table of fields, not int 3"]),
    ("string", ["Rails.stroke = 'abc' must be a number, not str"]),
    ("bad_json", ["is not valid JSON"]),
    ("range", ["Rails.stroke = -1 is outside the allowed range"]),
])
def test_bad_params_file(files, tmp_path, name, fragments):
    path = tmp_path / "missing.json" if name == "missing" else files[name]
    r = run_cli("--params", str(path), "modes", "--s1", "0", "--s2", "0")
    one_line_error(r, 2, *fragments)
    # the plant file is read the same way
    r = run_cli("--plant", str(path), "simulate", "--case", "4", "--trajectory", "line-2")
    one_line_error(r, 2, "--plant", *fragments[1:])


def test_errors_as_json(files):
    r = run_console_script("--params", str(files["list"]), "modes", "--s1", "0", "--s2",
                           "0", "--json")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    err = json.loads(r.stdout)
    assert err["exit_code"] == 2 and "not list" in err["error"]
    r = run_cli("simulate", "--seeds", "0", "--json")
    assert json.loads(r.stdout)["kind"] == "usage"


def test_unwritable_out_is_refused_before_computing(files):
    """Refused before the run, naming the file in the way (mkdir said "Not a
    directory", or only "File exists" when the folder itself is the file)."""
    blocked = files["blocked"]
    in_the_way = f"{str(blocked.parent)!r} is a file, not a folder"
    for args in (["simulate", "--case", "4", "--out", str(blocked)],
                 ["demo", "--out", str(blocked)],
                 ["reproduce", "--quick", "--out", str(blocked)],
                 ["modes", "--s1", "0", "--s2", "0", "--plot", str(blocked / "f.png")],
                 ["modes", "--s1", "0", "--s2", "0", "--plot",
                  str(blocked.parent / "f.png")]):
        r = run_cli(*args)
        one_line_error(r, 2, "cannot write to", in_the_way)
    assert not blocked.parent.is_dir()


@pytest.mark.parametrize("args,fragments", [
    (["simulate", "--seeds", "0"], ["argument --seeds: 0 must be >= 1"]),
    (["modes", "--s1", "0", "--s2", "0", "--points", "0", "--plot", "x.png"],
     ["argument --points: 0 must be >= 2"]),
    (["simulate", "--load", "abc"], ["argument --load: invalid float value: 'abc'"]),
    (["simulate", "--load", "-1"], ["load = -1.0 kg is outside the allowed range [0, 10]"]),
    (["simulate", "--case", "7"], ["argument --case: invalid choice: 7"]),
    (["simulate", "--aggressiveness", "2"], ["aggressiveness = 2.0 applies to the LQR"]),
    (["simulate", "--curvature", "p", "--match-p"],
     ["--match-p tunes the LQR: use it with --curvature lqr"]),
    (["simulate", "--t-end", "1"], ["t_end = 1 s ends before the evaluation window"]),
    (["modes", "--s1", "0.5", "--s2", "0"], ["s1 = 0.5 m exceeds the stroke"]),
    (["modes", "--s1=-0.0425", "--s2=-0.0425"], ["is singular", "stretched or folded"]),
    (["feedforward", "--trajectory", "circle"], ["unknown trajectory 'circle'"]),
    (["feedforward", "--trajectory", "line-0.5", "--model", "rigid", "--dt", "1e-9"],
     ["dt = 1e-09 s is outside the allowed range [1e-05, 0.05] s for 'line-0.5'"]),
    (["schedule", "--pcc=-1"],
     ["curvature_schedule.Pcc = -1.0 is outside the allowed range (0, 1000]"]),
    (["schedule", "--pcc", "nan"], ["curvature_schedule.Pcc = nan is outside"]),
    (["simulate", "--measure", "camera", "--t-end", "2"],
     ["the camera's last frame must come after", "allowed: t_end >= 2.012 s"]),
    (["modes", "--s1", "0", "--s2", "0", "--load", "inf"],
     ["build_model.load = inf is outside the allowed range [0, 10]"]),
    (["modes", "--s1", "0", "--s2", "0", "--n", "1000"],
     ["n = 1000 frequencies; allowed: 1..6"]),
    (["zero-dynamics", "--point", "nan", "0"], ["point = (nan, 0.0) must be E's position"]),
    (["simulate", "--plant", "p.json"],
     ["unrecognized arguments: --plant p.json", "--plant goes before the command"]),
    (["simulate", "--lod", "0.2"],
     ["unrecognized arguments: --lod 0.2 (see lambda-exu simulate --help)"]),
    # before any computing: the run was simulated, then refused, an empty folder left
    (["simulate", "--out", "z.npz"],
     ["--out writes a folder (run.npz, run.json, feedforward.npz, PNGs inside), but 'z.npz' names a .npz "
      "file; allowed: a folder name"]),
    # abbreviations are not options: a new option sharing the prefix would change them
    (["simulate", "--curvatur", "p"],
     ["unrecognized arguments: --curvatur p (see lambda-exu simulate --help)"]),
    # before the command: argparse took its value for the command ("invalid choice")
    (["--param", "p.json", "simulate"],
     ["unrecognized arguments: --param (see lambda-exu --help); before the command: "
      "--params, --plant"]),
    (["--param=p.json", "simulate"], ["unrecognized arguments: --param (see lambda-exu "
                                      "--help)"]),
    # a command's own option before it (it pointed to the top level's options)
    (["--load", "0.4", "simulate"],
     ["unrecognized arguments: --load before the command; an option of simulate, it goes "
      "after it: lambda-exu simulate --load ... (see lambda-exu simulate --help)"]),
    (["simulate", "--estimator", "refresh_nis=2"],
     ["--estimator applies to feedback = 'ee' or 'observe' only, not 'off'"]),
    (["simulate", "--feedback", "observe", "--ee-design", "E_error=5e-4"],
     ["--ee-design applies to feedback = 'ee' only, not 'observe'"]),
    (["simulate", "--feedback", "ee", "--estimator", "refresh_ni=2"],
     ["--estimator: unknown parameter 'estimator.refresh_ni'"]),
    (["simulate", "--feedback", "ee", "--estimator", "refresh_nis"],
     ["--estimator 'refresh_nis': expected FIELD=VALUE"]),
    (["simulate", "--feedback", "ee", "--estimator", "refresh_nis=-1"],
     ["EstimatorSettings.refresh_nis = -1 is outside the allowed range (0, inf]"]),
    (["simulate", "--feedback", "ee", "--step", "0.002", "--estimator", "relinearise=30"],
     ["relinearise = 30 samples exceeds relinearise_max = 25 samples at the sample time "
      "0.002 s"]),
])
def test_bad_options(tmp_path, args, fragments):
    one_line_error(run_cli(*args, cwd=tmp_path), 2, *fragments)
    assert not list(tmp_path.iterdir())  # nothing written


def test_unwritable_cache_does_not_stop_a_run(files, monkeypatch):
    """The feedforward cache is an optimisation: a cache folder that cannot be created
    gives a warning and the run goes on."""
    monkeypatch.setenv("LAMBDA_EXU_CACHE", str(files["blocked"]))
    cache._computed.cache_clear()
    with pytest.warns(RuntimeWarning, match="feedforward cache not written"):
        ff = lx.cached_feedforward(lx.ManipulatorParameters(), "line-2", "rigid")
    assert ff.model == "rigid"
    cache._computed.cache_clear()


def test_cache_entry_is_verified_on_load(tmp_path, monkeypatch):
    """A rigid feedforward copied over the elastic entry is not used as case 1's."""
    monkeypatch.setenv("LAMBDA_EXU_CACHE", str(tmp_path))
    params = lx.ManipulatorParameters()
    cache._computed.cache_clear()
    rigid = lx.cached_feedforward(params, "line-2", "rigid")
    key = cache.cache_key(params, "line-2", "elastic", params.drive.sample_time)
    entry = tmp_path / f"ff-line-2-elastic-{key}.npz"
    rigid.save(entry)  # the foreign file under the elastic entry's name
    cache._computed.cache_clear()
    ff = lx.cached_feedforward(params, "line-2", "elastic")
    assert ff.model == "elastic" and ff.q_e is not None  # recomputed, not the copy
    assert lx.Feedforward.load(entry).model == "elastic"  # and the entry repaired
    # an entry of other parameters under the right name is refused as well
    other = params.updated({"end_effector": {"mass": 0.3}})
    lx.rigid_feedforward(other, "line-2").save(
        tmp_path / f"ff-line-2-rigid-{cache.cache_key(params, 'line-2', 'rigid', 1e-3)}.npz")
    cache._computed.cache_clear()
    again = lx.cached_feedforward(params, "line-2", "rigid")
    np.testing.assert_array_equal(again.F, rigid.F)
    cache._computed.cache_clear()


def test_key_covers_the_code(monkeypatch):
    params = lx.ManipulatorParameters()
    k = cache.cache_key(params, "line-2", "elastic", 1e-3)
    monkeypatch.setattr(cache, "_code_hash", lambda: "another version of the code")
    assert cache.cache_key(params, "line-2", "elastic", 1e-3) != k


def test_unreachable_dask_scheduler(tmp_path, monkeypatch):
    from lambda_exu.experiments import sweep

    monkeypatch.setattr(sweep, "SCHEDULER_TIMEOUT", 1)  # a closed port: no need to wait
    spec = tmp_path / "s.toml"
    spec.write_text('[sweep]\nout = "out"\n[grid]\nload = [0.0]\n')
    r = run_cli("sweep", str(spec), "--backend", "dask", "--scheduler",
                "tcp://127.0.0.1:1", "--quiet")
    one_line_error(r, 2, "dask scheduler 'tcp://127.0.0.1:1' is unreachable")
    assert not (tmp_path / "out" / "results.csv").exists()


def test_sweep_spec_that_does_not_exist(tmp_path):
    r = run_cli("sweep", str(tmp_path / "nope.toml"))
    one_line_error(r, 2, "sweep spec file", "nope.toml' does not exist")


@pytest.mark.parametrize("field,value", [("drive", {"sample_time": 2e-3}),
                                         ("friction", {"identified_fraction": 1.0}),
                                         ("extra_load", {"mass": 0.0}),
                                         ("extra_load", {"mass": 0.4})])
def test_plant_field_a_run_takes_from_the_model(tmp_path, field, value):
    """A plant override the simulation would ignore is refused, not recorded as a model
    error that was never simulated; the model's own value too (0.4 kg: it ran with the
    run's load 0 without a word)."""
    path = tmp_path / "plant.json"
    path.write_text(json.dumps({field: value}))
    key = f"{field}.{next(iter(value))}"
    one_line_error(run_cli("--plant", str(path), "simulate", "--t-end", "2.1"), 2,
                   f"plant {key} = ", "a run takes it from the model")


def test_a_whole_plant_file_names_the_model_only_fields_and_runs(tmp_path):
    """A file from to_json names every field, the model-only ones at the model's
    values: a run, unlike a partial file that names one (refused above)."""
    import lambda_exu as lx

    plant = lx.ManipulatorParameters().updated({"long_link": {"youngs_modulus": 7.35e10}})
    path = tmp_path / "plant.json"
    path.write_text(plant.to_json())
    r = run_cli("--plant", str(path), "simulate", "--case", "4", "--trajectory", "line-2",
                "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["plant_difference"] == {
        "long_link.youngs_modulus": [7.35e10, 7e10]}


@pytest.mark.parametrize("damage", ["empty", "cut", "noise", "pickled"])
def test_damaged_run_file(tmp_path, damage):
    """A run file that is not a complete archive of arrays: one line naming the file."""
    from lambda_exu.storage import save_npz_atomic

    good = save_npz_atomic(tmp_path / "good.npz", {"t": np.linspace(0.0, 1.0, 50_000)},
                           {"x": 1})
    path = tmp_path / "run.npz"
    data = {"empty": b"", "cut": good.read_bytes()[:60_000],
            "noise": np.random.default_rng(0).bytes(5000)}.get(damage)
    if data is None:
        np.savez(path, t=np.array([{"x": 1}], dtype=object))
    else:
        path.write_bytes(data)
    one_line_error(run_cli("animate", "--run", str(path), "--out", str(tmp_path / "a.gif")),
                   2, f"{path} is not a lambda-exu .npz file")


def test_ctrl_c_inside_the_integration_is_an_interrupt(tmp_path):
    """A SIGINT that lands in the controller's pre-step (Python called from Exudyn's
    C++) reached the user as Exudyn's model error or pybind11's SystemError: exit 1
    with a traceback and Exudyn's failure banner on stdout (into --json). Now it is
    the CLI's interrupt (exit 130): its JSON error object alone on stdout."""
    script = tmp_path / "interrupted.py"
    script.write_text(textwrap.dedent("""
        import os, signal, sys
        from lambda_exu.controllers import closed_loop
        from lambda_exu.cli import main

        # Python's own handler even where the test runs with SIGINT ignored (a
        # background job of a shell, which the child would inherit)
        signal.signal(signal.SIGINT, signal.default_int_handler)

        call = closed_loop.CascadePair.__call__
        def interrupting(self, model, t):
            if t > 0.05:  # a real signal, raised wherever the interpreter is next
                os.kill(os.getpid(), signal.SIGINT)
            return call(self, model, t)
        closed_loop.CascadePair.__call__ = interrupting
        sys.exit(main(["simulate", "--t-end", "2", "--json"]))
    """))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 130, proc.stderr
    # --json: the error object is the whole of stdout, nothing else is printed
    assert json.loads(proc.stdout)["error"] == "interrupted by the user", proc.stdout
    assert proc.stderr == "", proc.stderr


def test_ctrl_c_in_a_user_function_is_a_keyboard_interrupt(monkeypatch):
    """In the API the interrupt is a KeyboardInterrupt. A SIGINT pending while the
    pre-step calls into Exudyn (``mbs.sys[...]``) comes out of pybind11 as a
    SystemError caused by the interrupt, which Exudyn passed on and ``except
    KeyboardInterrupt`` missed (seen in a new-user trial: 5 of 6 Ctrl-Cs)."""
    from lambda_exu.controllers import closed_loop

    def interrupting(self, model, t):
        raise SystemError("<built-in method> returned a result with an exception "
                          "set") from KeyboardInterrupt()

    monkeypatch.setattr(closed_loop.CascadePair, "__call__", interrupting)
    with pytest.raises(KeyboardInterrupt):
        lx.run_closed_loop(t_end=2.0)


@pytest.mark.parametrize("command", ["sweep", "robustness"])
def test_params_file_is_refused_where_the_spec_is_the_model(tmp_path, command):
    """A sweep or study takes its model from the spec's params.* keys (they key its
    results); a --params file was silently left out (the study ran the reference rig
    and exited 0, even for a file that does not exist)."""
    spec = tmp_path / "spec.toml"
    spec.write_text('[base]\ntrajectory = "line-0.5"\n')
    r = run_cli("--params", str(tmp_path / "missing.json"), command, str(spec))
    one_line_error(r, 2, f"--params does not apply to {command!r}", "params.<group>.<field>")


def test_only_a_failure_raised_from_an_interrupt_is_one():
    """A SystemError raised *from* the interrupt (pybind11's) is the interrupt; a
    solver failure raised while an interrupt was being handled (its __context__) is
    that failure, not a bare KeyboardInterrupt."""
    from lambda_exu.models.simulation import _interrupted

    try:
        raise SystemError("returned a result with an exception set") from KeyboardInterrupt()
    except SystemError as err:
        assert _interrupted(err)
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise RuntimeError("did not converge")
    except RuntimeError as err:
        assert isinstance(err.__context__, KeyboardInterrupt) and not _interrupted(err)


@pytest.mark.parametrize("argv, said", [
    (["--params", "p.json", "animate", "--run", "DIR"], "--params does not apply"),
    (["--params", "p.json", "--plant", "q.json", "animate", "--run", "DIR"],
     "--params, --plant do not apply"),
    (["animate", "--run", "DIR", "--load", "0.4"], "--load does not apply")])
def test_animate_run_refuses_what_it_would_leave_out(tmp_path, argv, said):
    """animate --run shows the run folder's own model, plant and load: --params,
    --plant and --load were left out without a word."""
    r = run_cli(*[str(tmp_path) if a == "DIR" else a for a in argv])
    one_line_error(r, 2, f"{said} to animate --run")

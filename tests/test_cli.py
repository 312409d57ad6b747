"""The console script as a user runs it."""
import json
import subprocess
import sys

import pytest

from lambda_exu.cli import main
from lambda_exu.storage import from_json


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "lambda_exu.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def test_modes_json(capsys):
    assert main(["modes", "--s1", "0.034", "--s2", "0.1114", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["f_hz"]) == 6
    assert out["f_hz"][0] == pytest.approx(4.86, rel=0.01)
    assert out["damping_ratio"][0] == pytest.approx(0.005, rel=0.01)


def test_modes_plot(tmp_path, capsys):
    png = tmp_path / "f.png"
    assert main(["modes", "--s1", "0", "--s2", "0", "--n", "3", "--plot", str(png),
                 "--points", "4", "--json"]) == 0
    assert png.stat().st_size > 1000


def test_modes_bad_pose_is_a_clear_error():
    r = run_cli("modes", "--s1", "0.5", "--s2", "0")
    assert r.returncode == 2
    assert "s1 = 0.5 m exceeds the stroke [-0.3, 0.3] m" in r.stderr
    assert "Traceback" not in r.stderr


def test_stray_positionals_are_named_with_the_missing_options(capsys):
    """``modes 5 5`` (values without their options): argparse alone says only that
    --s1 and --s2 are required."""
    assert main(["modes", "5", "5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "unrecognized arguments: 5 5; the following arguments are required: --s1, " \
           "--s2" in err
    assert main(["modes", "--s1", "0"]) == 2  # nothing stray: argparse's message alone
    assert "unrecognized" not in capsys.readouterr().err


def test_match_p_needs_the_lqr():
    r = run_cli("simulate", "--curvature", "p", "--match-p")
    assert r.returncode == 2
    assert "--match-p tunes the LQR: use it with --curvature lqr" in r.stderr


def test_params_override(tmp_path, capsys):
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"end_effector": {"mass": 0.5}}))
    assert main(["--params", str(f), "modes", "--s1", "0.034", "--s2", "0.1114",
                 "--n", "1", "--json"]) == 0
    heavier = json.loads(capsys.readouterr().out)["f_hz"][0]
    assert heavier < 4.8


def test_demo_writes_results(tmp_path):
    r = run_cli("demo", "--out", str(tmp_path / "res"), "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    for name in summary["files"]:
        assert (tmp_path / "res" / name).stat().st_size > 100
    written = {str(p.relative_to(tmp_path / "res")) for p in (tmp_path / "res").rglob("*")
               if p.is_file()}
    assert set(summary["files"]) == written - {"demo.json"}  # every file it wrote
    e = {row["case"]: row["e_max"] for row in summary["rows"]}
    assert e[1] < 0.1 * e[4]  # the headline: elastic feedforward beats rigid


def run_overshoot(out):
    return json.loads((out / "run.json").read_text())["metrics"]["end_overshoot"]


def test_simulate_with_seeds_shows_and_writes_the_mean(tmp_path, capsys):
    """With --seeds the text names the first run's seed and gives the mean over the
    seeds, and --out writes the score beside the first run."""
    out = tmp_path / "run"
    assert main(["simulate", "--trajectory", "line-2", "--measure", "camera", "--seeds",
                 "2", "--out", str(out), "--t-end", "3.6"]) == 0
    first, mean = capsys.readouterr().out.splitlines()[:2]
    assert "(camera measure, seed 0)" in first
    score = json.loads((out / "score.json").read_text())
    assert score["score"]["seeds"] == [0, 1] and "lambda-exu" in score["versions"]
    assert score["params"]["rails"]["stroke"] == 0.3 and score["plant_difference"] == {}
    e_max = score["score"]["e_max"]["mean"]
    assert mean.startswith("  mean over seeds 0-1:") and f"e_max {e_max * 1e3:.3f} mm" in mean
    over = score["score"]["end_overshoot"]["mean"]
    assert f"end overshoot {over * 1e3:.3f} mm" in mean  # the README tables quote it
    assert f"end overshoot {run_overshoot(out) * 1e3:.3f} mm" in first
    run = json.loads((out / "run.json").read_text())
    assert e_max != pytest.approx(run["metrics"]["e_max"])  # the mean, not seed 0's


def test_simulate_hands_the_estimator_options_to_the_run(capsys):
    """--estimator FIELD=VALUE reaches the run: 0.8 kg on the periodic refreshes alone
    is overconfident (mean NEES 168 over the motion; 5.0 with the default trigger),
    and the JSON echoes the settings used."""
    assert main(["simulate", "--feedback", "ee", "--load", "0.8", "--t-end", "2",
                 "--estimator", "refresh_nis=inf", "--estimator", "mass_prior=0.5",
                 "--json"]) == 0
    text = capsys.readouterr().out
    # strict JSON, which jq and JavaScript read: inf as a string
    out = json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in the JSON"))
    assert out["estimator"]["refresh_nis"] == "inf"
    assert from_json(text)["estimator"]["refresh_nis"] == float("inf")
    assert out["metrics"]["estimate_nees"] > 50.0


def test_simulate_with_the_estimator_names_the_estimate_s_seed(capsys):
    """The estimate's line is the first seed's (the mean is of the scores only) and
    says what a consistent NEES reads."""
    # to the evaluation window's end: the text is what is tested
    assert main(["simulate", "--feedback", "observe", "--seeds", "2",
                 "--t-end", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    est = [ln for ln in lines if ln.startswith("  estimate of E")]
    assert len(est) == 1 and est[0].startswith("  estimate of E, seed 0 over the motion:")
    assert "(2 if consistent)" in est[0]


def test_a_path_of_negative_coordinates_is_a_value():
    """The reachable points lie at negative coordinates: --path "-0.6,-0.5;..." is the
    option's value, not an unknown option (argparse reads '-0.6,...' as one)."""
    from lambda_exu.cli import _join_negative_paths, build_parser

    path = "-0.6,-0.5;-0.5,-0.55"
    args = build_parser().parse_args(
        _join_negative_paths(["workspace", "--path", path], "workspace"))
    assert args.path == path
    # an option after --path stays an option
    assert _join_negative_paths(["workspace", "--path", "--plot"], "workspace") == \
        ["workspace", "--path", "--plot"]


def test_none_gives_an_estimator_field_its_default(capsys):
    """--estimator relinearise=none: the field's default (None, 10 ms), also after a
    value; a field whose default is a number is not optional (one line, exit 2)."""
    from lambda_exu.cli import _loop_designs
    from lambda_exu.controllers.settings import RunSettings
    from lambda_exu.models.parameters import ManipulatorParameters
    from types import SimpleNamespace

    def designs(*items):
        args = SimpleNamespace(ee_design=None, estimator=list(items))
        return _loop_designs(args, RunSettings(feedback="ee"), ManipulatorParameters())

    assert designs("relinearise=None") == {}
    assert designs("relinearise=5", "relinearise=none") == {}
    assert designs("relinearise=5")["estimator"].relinearise == 5
    assert main(["simulate", "--feedback", "ee", "--estimator", "load_force_noise=none"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["lambda-exu: error: --estimator 'load_force_noise=none': "
                   "load_force_noise is not optional (default 0.02); allowed: a number, "
                   "inf or true/false"]


def test_a_command_says_when_it_compiles(monkeypatch, capsys):
    """When numba compiles a kernel during a command (not in its disk cache: 30-45 s
    of silence otherwise) the command says so, once; a command that compiles nothing
    says nothing. The compile is a fresh uncached function, not the toolkit's
    kernels, whose cache state the suite does not control."""
    numba = pytest.importorskip("numba")
    from lambda_exu import _jit
    from lambda_exu.controllers import closed_loop

    if not _jit.COMPILED:
        pytest.skip("numba's JIT is disabled")

    class Stop(Exception):
        """Not one the command catches: the run itself is not the test."""

    def compile_and_stop(*args, **kwargs):
        for k in range(2):  # two compiles, one notice
            numba.njit(lambda x, k=k: x + k)(1.0)
        raise Stop

    def stop(*args, **kwargs):
        raise Stop

    for run, said in ((compile_and_stop, 1), (stop, 0)):
        monkeypatch.setattr(closed_loop, "run_closed_loop", run)
        with pytest.raises(Stop):
            main(["simulate", "--feedback", "ee"])
        assert capsys.readouterr().err.count("compiling the online loop's kernels") == said


@pytest.mark.parametrize("extra, message", [
    (["--out", "a.avi"], "animation file a.avi must end in .gif or .mp4"),
    (["--snapshot", "10"], "--snapshot 10 s is outside the run [0, 3] s of 'line-0.5'")])
def test_animate_refuses_its_output_before_simulating(tmp_path, capsys, extra, message):
    """An output it cannot write or a time outside the run is refused before the run
    it would animate (one line, exit 2), not after it."""
    argv = ["animate", "--case", "1", "--trajectory", "line-0.5"] + [
        str(tmp_path / e) if e.endswith(".avi") else e for e in extra]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert "simulating" not in captured.out
    assert message.replace("a.avi", str(tmp_path / "a.avi")) in captured.err


def test_every_option_of_every_command_says_what_it_does():
    """--out, --backend and --workers of several commands had no help text."""
    import argparse

    from lambda_exu.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = [f"{name} {action.option_strings[0]}"
               for name, command in [("", parser), *sub.choices.items()]
               for action in command._actions
               if action.option_strings and action.help is None]
    assert missing == []


def test_a_forked_worker_says_once_that_it_compiles(capfd):
    """A sweep's forked workers compile, the parent nothing: each worker that compiles
    says so once (the notice only in the parent left the bar at 0 for 40 s)."""
    numba = pytest.importorskip("numba")
    import multiprocessing

    from lambda_exu import _jit

    if not _jit.COMPILED:
        pytest.skip("numba's JIT is disabled")

    def compile_two():
        for k in range(2):
            numba.njit(lambda x, k=k: x + k)(1.0)

    with _jit.compile_notice(lambda: print("NOTICE", file=sys.stderr, flush=True)):
        child = multiprocessing.get_context("fork").Process(target=compile_two)
        child.start()
        child.join(60)
        if child.is_alive():
            child.kill()
        assert child.exitcode == 0
        assert capfd.readouterr().err.count("NOTICE") == 1  # the worker's own, once
        compile_two()
    assert capfd.readouterr().err.count("NOTICE") == 1  # the parent's, once

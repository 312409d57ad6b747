"""The public API as a package to build on (the pattern of python-control's
``docstrings_test.py`` and ``kwargs_test.py``): every module declares ``__all__``, every
public function documents every parameter, unknown and non-applicable keyword arguments
raise, and the README's usage example runs as written."""
import dataclasses
import importlib
import inspect
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lambda_exu as lx

ROOT = Path(__file__).parents[1]


def _modules():
    for info in pkgutil.walk_packages(lx.__path__, "lambda_exu."):
        if info.name.endswith("__main__"):
            continue
        yield importlib.import_module(info.name)


def test_every_module_declares_all():
    missing = [m.__name__ for m in _modules()
               if not m.__name__.endswith("__init__") and not hasattr(m, "__all__")
               and _has_defs(m)]
    assert not missing, f"modules without __all__: {missing}"
    for m in _modules():
        for name in getattr(m, "__all__", ()):
            assert hasattr(m, name), f"{m.__name__}.__all__ names missing {name!r}"


def _has_defs(module) -> bool:
    return any(getattr(v, "__module__", None) == module.__name__
               for v in vars(module).values() if inspect.isfunction(v) or inspect.isclass(v))


def test_top_level_api():
    for name in lx.__all__:
        assert hasattr(lx, name), name
    # one name per concept: the plain integration and the closed-loop run differ
    assert lx.integrate is not lx.run_closed_loop
    assert not hasattr(lx, "simulate")
    # nothing public beside __all__ but the subpackages (PackageNotFoundError was)
    extra = [n for n in dir(lx) if not n.startswith("_") and n not in lx.__all__
             and not inspect.ismodule(getattr(lx, n))]
    assert extra == [], extra


def test_every_public_name_resolves_first_in_a_fresh_interpreter():
    # the names load on first use (PEP 562); within this session other tests have
    # imported their modules already, which hid a name that only resolved after them
    script = """
import sys
import lambda_exu
failed = []
for name in lambda_exu.__all__:
    for mod in [m for m in sys.modules if m.split(".")[0] == "lambda_exu"]:
        del sys.modules[mod]
    import lambda_exu
    try:
        getattr(lambda_exu, name)
    except Exception as exc:
        failed.append(f"{name}: {exc!r}")
print("\\n".join(failed))
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True, timeout=120)
    assert not out.stdout.strip(), out.stdout


def test_a_plain_closed_loop_imports_no_design_or_plotting_library():
    """Every CLI command, sweep worker and Dask worker starts by importing the closed
    loop: python-control (which imports matplotlib), scipy.signal and
    scipy.interpolate took 1.5 s of its 2.5 s and are needed only for an LQR design,
    a stable inversion or the camera (each imports its own on first use)."""
    script = """
import sys
import lambda_exu as lx
run = lx.run_closed_loop(case=4, trajectory="line-0.5", t_end=2.0)
heavy = [m for m in ("control", "scipy.signal", "scipy.interpolate", "matplotlib")
         if m in sys.modules]
print(",".join(heavy))
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True, timeout=300)
    assert out.stdout.strip() == "", out.stdout


_SECTION = re.compile(r"^\s*(Parameters|Attributes|Returns|Raises|Yields|Notes|Examples|"
                      r"See Also|References|Other Parameters)\s*\n\s*-{3,}\s*$", re.M)


def _documented(doc: str, section: str = "Parameters") -> set[str]:
    """Names in a numpy-style section: ``name : type``, ``a, b : type``, ``**kw``."""
    parts = _SECTION.split(doc or "")
    names: set[str] = set()
    for title, body in zip(parts[1::2], parts[2::2]):
        if title not in (section, "Other Parameters"):
            continue
        lines = [ln for ln in body.splitlines() if ln.strip()]
        if not lines:
            continue
        indent = min(len(ln) - len(ln.lstrip()) for ln in lines)
        for ln in lines:
            if len(ln) - len(ln.lstrip()) != indent:
                continue
            head = ln.split(" : ")[0] if " : " in ln else ln.rstrip(" :")
            for n in head.split(","):
                names.add(n.strip().lstrip("*"))
    return names


def _public_callables():
    for name in lx.__all__:
        obj = getattr(lx, name)
        if inspect.isfunction(obj) and obj.__module__.startswith("lambda_exu"):
            yield name, obj
        elif inspect.isclass(obj) and obj.__module__.startswith("lambda_exu") \
                and not issubclass(obj, BaseException):
            for mname, meth in vars(obj).items():
                if mname.startswith("_"):
                    continue
                fn = meth.__func__ if isinstance(meth, (classmethod, staticmethod)) else meth
                if inspect.isfunction(fn):
                    yield f"{name}.{mname}", fn


@pytest.mark.parametrize("name,fn", list(_public_callables()),
                         ids=[n for n, _ in _public_callables()])
def test_docstring_documents_every_parameter(name, fn):
    assert fn.__doc__, f"{name} has no docstring"
    params = [p for p in inspect.signature(fn).parameters.values()
              if p.name not in ("self", "cls")]
    if not params:
        return
    documented = _documented(inspect.getdoc(fn))
    missing = [p.name for p in params if p.name not in documented]
    assert not missing, f"{name}: parameters not in its docstring: {missing}"


def test_parameter_sets_document_their_fields():
    groups = [f.default_factory for f in dataclasses.fields(lx.ManipulatorParameters)]
    for cls in groups + [lx.RunSettings, lx.RunMetrics]:
        documented = _documented(inspect.getdoc(cls), "Attributes")
        missing = [f.name for f in dataclasses.fields(cls) if f.name not in documented]
        assert not missing, f"{cls.__name__}: fields not documented: {missing}"


def test_metrics_carry_units():
    units = lx.RunMetrics.units()
    assert set(units) == {f.name for f in dataclasses.fields(lx.RunMetrics)}
    assert units["e_max"] == "m" and units["peak_current"] == "A"


# -- keyword arguments ---------------------------------------------------------------
def test_unknown_keywords_raise():
    with pytest.raises(TypeError, match=r"unknown setting\(s\) \['bogus'\]"):
        lx.run_closed_loop(case=1, bogus=1)
    with pytest.raises(TypeError, match="bogus"):
        lx.build_model(bogus=1)
    with pytest.raises(TypeError, match="bogus"):
        lx.linearize(lx.ManipulatorParameters(), 0.0, 0.0, bogus=1)
    ff = lx.rigid_feedforward(lx.ManipulatorParameters(), "line-2")
    with pytest.raises(TypeError, match="bogus"):
        lx.replay(lx.ManipulatorParameters(), ff, bogus=1)
    with pytest.raises(TypeError, match="bogus"):
        lx.match_lqr_corrections(bogus=1)
    with pytest.raises(TypeError, match="unknown setting"):
        lx.RunSettings().replace(bogus=1)


@pytest.mark.parametrize("kwargs,match", [
    (dict(curvature="p", aggressiveness=2.0), "aggressiveness = 2.0 applies to the LQR"),
    (dict(curvature="off", x_max=(1e-3, 0.1)), "x_max = .* applies to the LQR only"),
    (dict(curvature="off", Pcc=2.0), "Pcc = 2.0 applies to curvature control only"),
    (dict(curvature="off", high_pass=0.3), "high_pass = 0.3 applies to curvature"),
    (dict(curvature="lqr", flexible=False), "needs the flexible plant"),
    (dict(load="0.4"), "load = '0.4' must be a number, not str"),
    (dict(case=7), "case = 7; allowed: 1, 2, 3, 4"),
    (dict(seed=-1), r"seed = -1 is outside the allowed range \[0, inf\)"),
    (dict(trajectory="circle"), "trajectory = 'circle'; allowed: 'line-0.5'"),
    (dict(friction=1), "friction = 1 must be true or false"),
])
def test_settings_refuse_bad_and_non_applicable_values(kwargs, match):
    with pytest.raises(lx.ParameterError, match=match):
        lx.RunSettings(**kwargs)


def test_build_model_refuses_arguments_that_do_not_apply():
    motion = lambda t: (0.0, 0.0)  # noqa: E731
    with pytest.raises(ValueError, match="motion= applies to actuation = 'position'"):
        lx.build_model(actuation="force", motion=motion)
    with pytest.raises(ValueError, match="controller= applies to actuation = 'force'"):
        lx.build_model(controller=lambda m, t: (0.0, 0.0))
    with pytest.raises(ValueError, match="forces= applies to actuation = 'force'"):
        lx.build_model(forces=motion)
    with pytest.raises(ValueError, match="reduced= needs damping="):
        from lambda_exu.models.reduction import reduce_link
        lx.build_model(reduced=reduce_link(lx.ManipulatorParameters()))
    with pytest.raises(ValueError, match="apply to the flexible link only"):
        lx.build_model(flexible=False, damping=1e-3)
    ff = lx.rigid_feedforward(lx.ManipulatorParameters(), "line-2")
    with pytest.raises(ValueError, match="pd applies to force actuation only"):
        lx.replay(lx.ManipulatorParameters(), ff, pd=(1.0, 1.0))


# -- the README's example --------------------------------------------------------------
def test_readme_example_runs_as_written(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    example = next(b for b in blocks if b.startswith("import lambda_exu as lx"))
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(example, "README.md", "exec"), scope)
    run = scope["run"]
    assert isinstance(run, lx.Run) and isinstance(run.metrics, lx.RunMetrics)
    assert run.meta["plant_difference"]  # the example runs on a perturbed plant
    pngs = list((tmp_path / "results").rglob("*.png"))
    assert pngs and all(p.stat().st_size > 1000 for p in pngs)
    assert np.isfinite(run.metrics.e_max)


def test_feedforward_carries_its_bvp_report():
    ff = lx.cached_feedforward(lx.ManipulatorParameters(), "line-2", "elastic")
    report = ff.bvp
    assert isinstance(report, lx.BVPReport) and report.success
    assert report.max_residual <= 1e-8 and report.nodes > 100  # solved at tol 1e-8
    assert lx.cached_feedforward(lx.ManipulatorParameters(), "line-2", "rigid").bvp is None


def test_a_motion_must_span_the_grid():
    """A motion shorter than 10 grid steps would fall between samples (zero forces and
    a jump of the reference): refused, naming the duration and the allowed range."""
    short = lx.line((-0.6, -0.5), (-0.75, -0.25), T=0.005, name="short")
    with pytest.raises(lx.TrajectoryError, match=r"T = 0.005 s .* spans fewer than 10 "
                                                 r"grid steps .* allowed: T >= 0.01 s"):
        lx.rigid_feedforward(lx.ManipulatorParameters(), short)
    assert lx.line((-0.6, -0.5), (-0.6, -0.49), T=0.01).time_grid(1e-3).size > 10


def test_settings_round_trip_through_json():
    import json

    case = lx.ControlCase(9, False, False, lx.CASES[1].gains, "rigid")
    s = lx.RunSettings(case=case, seed=np.int64(2), load=np.float64(0.2),
                       curvature="lqr", x_max=(2e-3, 0.1))
    assert lx.RunSettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    assert type(s.seed) is int and type(s.load) is float
    with pytest.raises(lx.ParameterError, match="Pcc = 0 with curvature = 'lqr'"):
        lx.RunSettings(curvature="lqr", Pcc=0.0)
    with pytest.raises(lx.ParameterError, match="ee_design= applies to feedback = 'ee'"):
        from lambda_exu.controllers.ee_feedback import EEFeedbackDesign
        lx.run_closed_loop(feedback="observe", ee_design=EEFeedbackDesign())


@pytest.mark.parametrize("call", [
    lambda p: lx.linearize(p, 0.0, 0.0, movers="loose"),
    lambda p: lx.build_model(p, load=-1.0),
    lambda p: lx.build_model(p, load=float("inf")),
    lambda p: lx.integrate(lx.build_model(p), -1.0),
    lambda p: lx.ControlCase(5, False, False, None, "flat"),
])
def test_bad_input_is_a_lambda_exu_error(call):
    """Every expected failure is a LambdaExuError (and, for bad input, a ValueError)."""
    with pytest.raises(lx.ParameterError):
        call(lx.ManipulatorParameters())


def test_build_model_takes_numpy_and_boolean_loads():
    p = lx.ManipulatorParameters()
    assert lx.build_model(p, load=np.float32(0.25)).load_mass == pytest.approx(0.25)
    assert lx.build_model(p, load=False).load_mass == 0.0
    assert lx.build_model(p, load=True).load_mass == p.extra_load.mass


def test_the_package_raises_no_bare_value_error():
    """Input checks raise ParameterError or a kind of it, which callers can tell from a
    bug's ValueError (the console script's own usage errors aside)."""
    root = Path(lx.__file__).parent
    bare = [f"{path.relative_to(root)}:{n}" for path in root.rglob("*.py")
            if path.name != "cli.py"
            for n, line in enumerate(path.read_text().splitlines(), 1)
            if re.search(r"raise ValueError\b", line)]
    assert not bare, bare


def test_numpy_scalars_in_overrides_become_python_numbers():
    import json

    p = lx.ManipulatorParameters().updated({"long_link": {"n_length": np.int64(50),
                                                          "youngs_modulus": np.float32(7e10)}})
    assert type(p.long_link.n_length) is int and p.long_link.n_length == 50
    assert type(p.long_link.youngs_modulus) is float
    json.dumps(p.to_dict())  # what a run records


def test_a_run_prints_as_one_line_of_what_was_run_and_its_scores():
    """repr(Run) was the dataclass's: every signal array and the parameters three
    times, hundreds of lines in a notebook."""
    run = lx.run_closed_loop(case=2, trajectory="line-0.5", t_end=2.0)
    text = repr(run)
    assert "\n" not in text and len(text) < 300, text
    assert text.startswith("Run(case=2, trajectory='line-0.5', load=0.0,")
    assert f"e_max={run.metrics.e_max:.4g} m" in text and "2001 samples" in text
    # a custom ControlCase is not Table 1's case of its number
    custom = dataclasses.replace(run, settings=run.settings.replace(
        case=lx.ControlCase(2, True, True, lx.CASES[1].gains, "rigid")))
    assert repr(custom).startswith("Run(case='custom 2',")
    # and its feedforward's (every array before)
    assert repr(run.ff) == (f"Feedforward(model='elastic', trajectory='line-0.5', "
                            f"{run.ff.t.size} samples over [0, {run.ff.t[-1]:g}] s, dt = "
                            f"0.001 s; peak |s| {abs(run.ff.s).max():.4g} m, |i| "
                            f"{abs(run.ff.i).max():.4g} A)")

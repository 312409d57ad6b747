"""Command-line interface: ``lambda-exu <command> ...``.

Every number the commands print as JSON (``--json``) is in SI units (m, s, kg, A, Hz
where a key says ``_hz``), the same as the Python API. Expected failures print one line
(``lambda-exu: error: ...`` for bad input, ``lambda-exu: failed: ...`` for a failed
computation or an interrupt, or ``{"error": ..., "kind": ..., "exit_code": ...}`` with
``--json``) and exit with the code below; no traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import warnings
from pathlib import Path

from .exceptions import (InversionError, LambdaExuError, ParameterError,
                         SweepInterrupted)
from .models.parameters import ManipulatorParameters
from .storage import from_json, to_json, write_text_atomic

__all__ = ["main", "build_parser", "EXIT_CODES"]

#: options of the console script itself, given before the command
GLOBAL_OPTIONS = ("--params", "--plant")
#: the commands that simulate a plant apart from the model (``--plant``)
PLANT_COMMANDS = ("simulate", "animate")
#: commands a spec drives: their model is the spec's (``params.*`` keys in each case,
#: which key its result), so a ``--params`` file would be silently left out
SPEC_COMMANDS = ("sweep", "robustness")
#: exit codes of the console script
EXIT_CODES = {"ok": 0, "failed cases": 1, "bad input": 2, "run failed": 3,
              "interrupted": 130}

EPILOG = """exit codes: 0 success; 1 a sweep or study finished with failed cases;
2 bad input (a value outside its range, a missing or unreadable file, a folder that
cannot be written); 3 a computation failed (inversion did not converge, closed loop
unstable, solver failure); 130 interrupted (finished sweep cases are kept).
Numbers in --json output are SI (m, s, kg, A; Hz where the key ends in _hz)."""


class InputError(ParameterError):
    """A file or folder named on the command line that cannot be used."""


class _UsageError(ParameterError):
    """An option that does not parse (argparse's message, on one line)."""


#: the --json option of every command
JSON_HELP = "print the result (or the error) as one JSON object on stdout"


class _Parser(argparse.ArgumentParser):
    """argparse with its errors raised, so that they print as one line (or JSON), and
    options spelt out: an abbreviation that works today (``--curvatur``) would stop
    working, or mean another option, once a new option shares its prefix."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        raise _UsageError(f"{message} (see {self.prog} --help)")


# -- argument types and checks -----------------------------------------------------------
def _int_at_least(low: int, why: str = ""):
    """argparse type: an integer >= ``low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} must be >= {low}{why}")
        return value
    return parse


_positive_int = _int_at_least(1)
_at_least_two = _int_at_least(2, " (a plot needs two poses)")


def _read_json(path: str, option: str) -> dict:
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise InputError(f"cannot read {option} file {path!r}: "
                         f"{err.strerror or err}") from None
    try:
        return from_json(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{option} file {path!r} is not valid JSON: {err}") from None


def _params(args) -> ManipulatorParameters:
    """The model parameters (``--params``, partial JSON over the reference set)."""
    if getattr(args, "params", None):
        return _parameter_set(args.params, "--params", ManipulatorParameters())
    return ManipulatorParameters()


def _plant(args, model: ManipulatorParameters) -> ManipulatorParameters:
    """The plant (``--plant``, partial JSON over the model); default the model."""
    if getattr(args, "plant", None):
        return _parameter_set(args.plant, "--plant", model, plant=True)
    return model


def _parameter_set(path: str, option: str, base: ManipulatorParameters,
                   plant: bool = False) -> ManipulatorParameters:
    data = _read_json(path, option)
    try:
        params = base.updated(data)
    except ParameterError as err:
        raise InputError(f"{option} file {path!r}: {err}") from None
    if plant:
        from .controllers.closed_loop import MODEL_ONLY_FIELDS

        # named in a partial file, refused whatever the value: the model's own value
        # passed the run's check and the run went ahead without the change the file
        # seemed to ask for; a whole set (to_json) names every field, and the run
        # refuses those that differ from the model's
        given = [(f"{g}.{k}", v) for g, fields in data.items() for k, v in fields.items()]
        whole = {key for key, _ in given} == {
            f"{g}.{k}" for g, fields in params.to_dict().items() for k in fields}
        for key, value in given:
            if key in MODEL_ONLY_FIELDS and not whole:
                raise InputError(f"{option} file {path!r}: plant {key} = {value!r}, but "
                                 f"a run takes it from the model: "
                                 f"{MODEL_ONLY_FIELDS[key]}; leave it out of a partial "
                                 f"{option} file (a whole one, from to_json, may hold it)")
    return params


def _is_file(path: Path) -> bool:
    try:
        return path.exists() and not path.is_dir()
    except OSError:  # an unreadable parent: not known to be a file
        return False


def _writable_dir(path: str | os.PathLike, option: str) -> Path:
    """Create ``path`` and check that a file can be written there, before computing."""
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as err:
        reason = err.strerror or str(err)
        blocker = next((p for p in (folder, *folder.parents) if _is_file(p)), None)
        if blocker is not None:  # mkdir says only "File exists"
            reason = f"{str(blocker)!r} is a file, not a folder"
        raise InputError(f"cannot write to {option} {str(folder)!r}: {reason}") from None
    return folder


def _writable_file(path: str | None, option: str) -> None:
    if path:
        _writable_dir(Path(path).resolve().parent, option)


def _print_json(obj) -> None:
    print(to_json(obj, indent=None))


# -- commands ----------------------------------------------------------------------------
def _cmd_demo(args) -> int:
    from .experiments.demo import run_demo

    _writable_dir(args.out, "--out")
    summary = run_demo(args.out, _params(args), progress=not args.json)
    if args.json:
        _print_json(summary)
    else:
        print("line-0.5, closed loop with drive control (ideal measurement):")
        for r in summary["rows"]:
            print(f"  case {r['case']} ({r['feedforward']} feedforward): e_rms "
                  f"{r['e_rms'] * 1e3:.3f} mm, e_max {r['e_max'] * 1e3:.3f} mm")
        print(f"results under {args.out}/")
    return 0


def _cmd_modes(args) -> int:
    import numpy as np

    from .models import kinematics
    from .models.linear import (feasible_sum_range, free_frequencies_over_stroke,
                                frequencies_over_stroke, linearize)

    params = _params(args)
    _writable_file(args.plot, "--plot")
    kinematics.forward(params, args.s1, args.s2)  # clear error for bad poses
    lin = linearize(params, args.s1, args.s2, movers="locked", load=args.load)
    f = lin.frequencies(args.n)
    poles = lin.poles()
    poles = poles[poles.imag > 0]
    poles = poles[np.argsort(np.abs(poles))][:args.n]
    out = {"s1": args.s1, "s2": args.s2, "f_hz": f.tolist(),
           "damping_ratio": (-poles.real / np.abs(poles)).tolist()}
    if args.plot:
        from .plotting import plot_frequencies_over_stroke

        lo, hi = feasible_sum_range(params)
        sums = np.linspace(lo, hi, args.points)
        freqs = frequencies_over_stroke(params, sums, n=3)
        free = free_frequencies_over_stroke(params, sums, n=3)
        plot_frequencies_over_stroke(sums, freqs, kinematics.toggle_sum(params), args.plot,
                                     free=free)
        out["plot"] = args.plot
    if args.json:
        _print_json(out)
    else:
        print("locked-mover eigenfrequencies [Hz]: " + ", ".join(f"{x:.3f}" for x in f))
    return 0


def _cmd_feedforward(args) -> int:
    from .inversion.elastic import elastic_feedforward
    from .inversion.rigid import rigid_feedforward

    params = _params(args)
    _writable_file(args.out, "--out")
    _writable_file(args.plot, "--plot")
    invert = rigid_feedforward if args.model == "rigid" else elastic_feedforward
    ff = invert(params, args.trajectory, dt=args.dt, friction=args.friction)
    if args.out:
        ff.save(args.out)
    if args.plot:
        ff.plot(args.plot)
    summary = {"trajectory": ff.trajectory, "model": ff.model, "dt": args.dt,
               "peak": ff.peaks(), "out": args.out}
    if ff.bvp is not None:
        summary["bvp"] = ff.bvp.as_dict()
    if args.json:
        _print_json(summary)
    else:
        pk = {k: " / ".join(f"{v:.4g}" for v in pair)
              for k, pair in summary["peak"].items()}  # movers 1 / 2
        print(f"{ff.model} feedforward of {ff.trajectory}: peak |s| {pk['s']} m, "
              f"|v| {pk['v']} m/s, |F| {pk['F']} N, |i| {pk['i']} A (movers 1 / 2)")
        for option, path in (("--out", args.out), ("--plot", args.plot)):
            if path:
                print(f"  {option}: {path}")
    return 0


def _cmd_zero_dynamics(args) -> int:
    import numpy as np

    from .inversion.elastic import zero_dynamics

    zd = zero_dynamics(_params(args), tuple(args.point))
    ev = zd.eigenvalues
    hz = np.abs(ev) / (2 * np.pi)
    out = {"point": args.point,
           "eigenvalues": [[float(e.real), float(e.imag)] for e in ev],
           "unstable": [[float(e.real), float(e.imag)] for e in zd.unstable],
           "modulus_hz": hz.tolist()}
    if args.json:
        _print_json(out)
    else:
        print(f"internal dynamics at E = {tuple(args.point)} m (1/s):")
        for e in ev:
            print(f"  {e.real:10.2f} {e.imag:+10.2f}j" + ("   unstable" if e.real > 0 else ""))
    return 0


def _run_settings(args):
    """:class:`RunSettings` from the options derived from its fields."""
    from .controllers.settings import RunSettings, setting_fields

    given = {f.name: getattr(args, f.name) for f in setting_fields(cli_only=True)
             if getattr(args, f.name) is not None}
    if given.get("x_max") is not None:
        given["x_max"] = tuple(given["x_max"])
    return RunSettings(**given)


def _loop_designs(args, settings, params) -> dict:
    """``ee_design`` and ``estimator`` keywords from ``--ee-design`` / ``--estimator``
    FIELD=VALUE options (values as in a sweep spec's TOML: 2.0, inf, 5, true),
    checked as a sweep checks its 'ee_design.<field>' / 'estimator.<field>' keys."""
    import tomllib

    from .controllers.closed_loop import check_loop_designs
    from .experiments.sweep import case_designs, check_key, design_field

    keys = {}
    for prefix, option, given in (("ee_design", "--ee-design", args.ee_design),
                                  ("estimator", "--estimator", args.estimator)):
        for item in given or ():
            name, sep, text = item.partition("=")
            key = f"{prefix}.{name.strip()}"
            if sep and text.strip().lower() == "none":
                # None is no TOML value: the default of the fields that have one
                try:
                    default = design_field(key)[1].default
                except LambdaExuError as err:
                    raise ParameterError(f"{option}: {err}") from None
                if default is not None:
                    raise ParameterError(f"{option} {item!r}: {name.strip()} is not "
                                         f"optional (default {default!r}); allowed: a "
                                         "number, inf or true/false")
                keys.pop(key, None)
                continue
            try:
                value = tomllib.loads(f"v = {text.strip()}")["v"] if sep else None
            except tomllib.TOMLDecodeError:
                value = None
            if value is None:
                raise ParameterError(f"{option} {item!r}: expected FIELD=VALUE with a "
                                     "number, inf, true/false or none")
            try:
                check_key(key, value)
            except LambdaExuError as err:
                raise ParameterError(f"{option}: {err}") from None
            keys[key] = value
    designs = case_designs(keys)
    check_loop_designs(settings, **designs, h=settings.sample_time(params),
                       names={"ee_design": "--ee-design", "estimator": "--estimator"})
    return designs


def _cmd_simulate(args) -> int:
    from .controllers.closed_loop import RUN_FILES, check_run_folder, run_closed_loop
    from .experiments.scoring import score

    params = _params(args)
    plant = _plant(args, params)
    if args.out:
        # before any computing: a file's name would have become an empty folder
        check_run_folder(args.out, "--out", f"{', '.join(RUN_FILES)}, PNGs")
        _writable_dir(args.out, "--out")
    settings = _run_settings(args)
    designs = _loop_designs(args, settings, params)
    match = None
    if args.match_p:
        if settings.curvature != "lqr":
            raise ParameterError("--match-p tunes the LQR: use it with --curvature lqr")
        if args.aggressiveness is not None:
            raise ParameterError("--match-p finds the aggressiveness: leave out "
                                 f"--aggressiveness {args.aggressiveness:g}")
        from .controllers.tuning import match_lqr_corrections

        # the runs the match is made on are the ones simulated, but for what it sets
        tune = {k: v for k, v in dataclasses.asdict(settings).items()
                if k not in ("case", "trajectory", "load", "Pcc", "curvature",
                             "aggressiveness")}
        match = match_lqr_corrections(params, settings.trajectory, settings.load,
                                      settings.Pcc, plant=plant, **tune)
        settings = settings.replace(aggressiveness=match.aggressiveness)
    runs = [run_closed_loop(settings, params=params, plant=plant, seed=settings.seed + k,
                            **designs) for k in range(args.seeds)]
    run = runs[0]
    if args.out:
        run.save(args.out)
    m = run.metrics.to_dict()
    # the run's own: with what it derived (x_max of an LQR on a rigid feedforward)
    settings_out = run.meta["settings"]
    out = {"settings": settings_out, "metrics": m,
           "plant_difference": run.meta["plant_difference"], "out": args.out}
    for name, value in designs.items():
        out[name] = dataclasses.asdict(value)
    if match is not None:
        out["lqr_match"] = dataclasses.asdict(match)
    if len(runs) > 1:
        out["score"] = score(runs)
        if args.out:
            write_text_atomic(Path(args.out) / "score.json", to_json(
                {"settings": settings_out, "score": out["score"],
                 **{name: out[name] for name in designs},
                 "params": run.meta["params"],
                 "plant_difference": run.meta["plant_difference"],
                 "versions": run.meta["versions"]}, indent=2))
    if args.json:
        _print_json(out)
    else:
        s = settings
        on = [f"curvature {s.curvature}"] if s.curvature != "off" else []
        if s.feedback != "off":
            on.append(f"feedback {s.feedback}" + (" with accelerometer"
                                                  if s.accelerometer else ""))
        on.append(f"{s.measure} measure")
        seed = f", seed {s.seed}" if len(runs) > 1 else ""
        print(f"case {s.case}, {run.meta['trajectory']}, load {s.load:g} kg "
              f"({', '.join(on)}{seed}): e_rms "
              f"{m['e_rms'] * 1e3:.3f} mm, e_max {m['e_max'] * 1e3:.3f} mm, end overshoot "
              f"{m['end_overshoot'] * 1e3:.3f} mm; mover e_rms "
              f"{m['mover_e_rms'][0] * 1e6:.1f} / {m['mover_e_rms'][1] * 1e6:.1f} um")
        if len(runs) > 1:
            sc = out["score"]
            print(f"  mean over seeds {sc['seeds'][0]}-{sc['seeds'][-1]}: e_rms "
                  f"{sc['e_rms']['mean'] * 1e3:.3f} mm "
                  f"(std {sc['e_rms']['std'] * 1e3:.3f}), "
                  f"e_max {sc['e_max']['mean'] * 1e3:.3f} mm (std "
                  f"{sc['e_max']['std'] * 1e3:.3f}), end overshoot "
                  f"{sc['end_overshoot']['mean'] * 1e3:.3f} mm")
        if m.get("estimate_e_rms") is not None:
            print(f"  estimate of E{seed} over the motion: rms error "
                  f"{m['estimate_e_rms'] * 1e3:.4f} mm, mean NEES "
                  f"{m['estimate_nees']:.2f} (2 if consistent); load learnt "
                  f"{m['estimate_mass_end']:.3f} kg")
    return 0


def _cmd_schedule(args) -> int:
    from .controllers.curvature import curvature_schedule, design_mode, state_maxima
    from .controllers.settings import LQR_AGGRESSIVENESS, PCC
    from .inversion.cache import cached_feedforward
    from .models.kinematics import toggle_sum

    params = _params(args)
    _writable_file(args.plot, "--plot")
    # the LQR's Bryson scales come from the trajectory it tracks
    x_max = state_maxima(design_mode(params),
                         cached_feedforward(params, args.trajectory, "elastic"))
    aggressiveness = LQR_AGGRESSIVENESS if args.aggressiveness is None else args.aggressiveness
    sched = curvature_schedule(params, x_max, PCC if args.pcc is None else args.pcc,
                               aggressiveness)
    table = dict(sched.as_table(), trajectory=args.trajectory,
                 aggressiveness=aggressiveness)
    if args.plot:
        from .plotting import plot_schedule

        plot_schedule(sched.mode, toggle_sum(params), args.plot)
        table["plot"] = args.plot
    if args.json:
        _print_json(table)
    else:
        print(" s1+s2 [m]  f1 [Hz]    d_m      k_m      c_m       r      Q11     Q21"
              "    k_lqr")
        for row in zip(*(table[k] for k in ("s_sum", "f1_hz", "d_m", "k_m", "c_m", "r",
                                            "Q11", "Q21")), table["k_lqr"]):
            *vals, k = row
            print(" ".join(f"{v:8.4g}" for v in vals) + f"  {k[0]:.4g}, {k[1]:.4g}")
    return 0


def _cmd_sweep(args) -> int:
    from .experiments.sweep import run_sweep

    summary = run_sweep(args.spec, backend=args.backend, workers=args.workers,
                        scheduler=args.scheduler, progress=not args.quiet,
                        retry_failed=args.retry_failed)
    if args.json:
        _print_json({"done": summary.done, "failed": summary.failed,
                     "skipped": summary.skipped, "failed_before": summary.failed_before,
                     "first_error": summary.first_error, "table": str(summary.csv)})
    else:
        print(summary)
    # the table holds failed cases, of this run or an earlier one
    return 1 if summary.failed or summary.failed_before else 0


def _cmd_robustness(args) -> int:
    from .experiments.robustness import run_robustness

    res = run_robustness(args.spec, backend=args.backend, workers=args.workers,
                         scheduler=args.scheduler, progress=not args.quiet,
                         retry_failed=args.retry_failed)
    rows = [r for r in res.percentiles if r["metric"] == "e_max"]
    sensitive = res.most_sensitive()
    if args.json:
        _print_json({"done": res.summary.done, "failed": res.summary.failed,
                     "skipped": res.summary.skipped, "e_max": rows,
                     "most_sensitive": sensitive,
                     "files": {"samples": str(res.samples_csv),
                               "percentiles": str(res.percentiles_csv),
                               "tornado": str(res.tornado_csv)}})
    else:
        print(f"{'configuration':<36} {'n':>4} {'failed':>6}  e_max P50 / P90 / P99 [mm]"
              "  most sensitive (+-oat)")
        for r in rows:
            print(f"{r['config']:<36} {r['n']:>4} {r['failed']:>6}  {1e3 * r['P50']:7.3f} "
                  f"{1e3 * r['P90']:7.3f} {1e3 * r['P99']:7.3f}  "
                  f"{sensitive.get(r['config'], '-')}")
        plots = ", ".join(str(p) for p in (res.box_png, res.tornado_png) if p is not None)
        print(f"{res.summary}; plots {plots}")
    return 1 if res.summary.failed or res.summary.failed_before else 0


def _cmd_reproduce(args) -> int:
    from .experiments.paper import reproduce

    _writable_dir(args.out, "--out")
    out = reproduce(args.out, quick=args.quick, params=_params(args), workers=args.workers,
                    model_error=not args.no_model_error, beyond=not args.no_beyond)
    if args.json:
        _print_json(out)
    else:
        print(f"report {out['report']}; {len(out['figures'])} figures, "
              f"{len(out['tables'])} tables under {args.out}")
    return 0


def _cmd_animate(args) -> int:
    import time
    from pathlib import Path

    from .visual.mechanism import RunRecord, animate_run, check_animation_file, snapshot

    _writable_file(args.out, "--out")
    if args.out and args.snapshot is None:
        check_animation_file(args.out)  # before the run it would animate
    magnification = "auto" if args.magnification is None else args.magnification
    if args.run:
        if args.case is not None or args.trajectory is not None:
            raise ValueError("give either --run DIR or --case/--trajectory, not both")
        given = [o for o, v in (("--params", args.params), ("--plant", args.plant),
                                 ("--load", args.load is not None)) if v]
        if given:  # they would be left out without a word
            raise InputError(f"{', '.join(given)} {'does' if len(given) == 1 else 'do'} "
                             "not apply to animate --run: the run folder holds the "
                             "model, plant and load it was simulated with")
        record = RunRecord.load(args.run)
        default = Path(args.run) / "animation.gif"
    else:
        from .controllers.closed_loop import run_closed_loop

        if args.case is None or args.trajectory is None:
            raise ValueError("give --run DIR (a folder written by simulate --out) or "
                             "both --case N and --trajectory T")
        if args.snapshot is not None:
            from .inversion.trajectories import get_trajectory

            t_end = get_trajectory(args.trajectory).t_end
            if not 0.0 <= args.snapshot <= t_end:
                raise ParameterError(f"--snapshot {args.snapshot:g} s is outside the run "
                                     f"[0, {t_end:g}] s of {args.trajectory!r}")
        t0 = time.perf_counter()
        load = 0.0 if args.load is None else args.load
        print(f"simulating case {args.case} on {args.trajectory}, load {load:g} kg "
              "...", flush=True)
        params = _params(args)
        run = run_closed_loop(case=args.case, trajectory=args.trajectory, load=load,
                              params=params, plant=_plant(args, params))
        print(f"  done in {time.perf_counter() - t0:.1f} s")
        record = RunRecord.from_run(run)
        load = f"-load{load:g}" if load else ""
        default = Path("results") / f"animation_case{args.case}_{args.trajectory}{load}.gif"
    if args.snapshot is not None:
        out = Path(args.out or default.with_name(default.stem + f"_t{args.snapshot:g}.png"))
        snapshot(record, args.snapshot, out, magnification=magnification,
                 error_panel=True)
        print(f"snapshot at t = {args.snapshot:g} s: {out}")
        return 0
    out = Path(args.out or default)
    animate_run(record, out, fps=args.fps, speed=args.speed, magnification=magnification,
                progress=True)
    return 0


def _cmd_workspace(args) -> int:
    from .visual.workspace import parse_path, plot_workspace

    _writable_file(args.plot, "--plot")
    params = _params(args)
    user = {"user path": parse_path(args.path)} if args.path else None
    plot_workspace(params, args.plot, user, progress=True)  # says where and how long
    return 0


# -- parser ------------------------------------------------------------------------------
def _add_setting_options(parser: argparse.ArgumentParser) -> None:
    """One option per :class:`RunSettings` field, with its help, unit and choices."""
    from .controllers.settings import setting_fields

    for f in setting_fields(cli_only=True):
        meta = f.metadata
        flag = "--" + f.name.lower().replace("_", "-")
        unit = f" [{meta['unit']}]" if meta["unit"] else ""
        default = "" if f.default is None else f" (default {f.default})"
        help_ = f"{meta['help']}{unit}{default}"
        if isinstance(f.default, bool):
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction,
                                default=None, help=help_)
            continue
        if f.name == "x_max":  # the one pair among the settings
            parser.add_argument(flag, dest=f.name, type=float, nargs=2, default=None,
                                metavar=("Q", "QDOT"), help=help_)
            continue
        kind = int if isinstance(f.default, int) else (str if isinstance(f.default, str)
                                                       else float)
        parser.add_argument(flag, dest=f.name, type=kind, default=None,
                            choices=list(meta["choices"]) or None, help=help_)


def _add_study_options(parser: argparse.ArgumentParser, spec_help: str) -> None:
    """The options of the commands that run a study on the sweep driver."""
    parser.add_argument("spec", help=spec_help)
    parser.add_argument("--backend", choices=["serial", "processes", "dask"], default=None,
                        help="where the runs go (default: the spec's backend, else "
                             "serial); results do not depend on it")
    parser.add_argument("--workers", type=_positive_int, default=None,
                        help="local processes or LocalCluster workers (default: the "
                             "spec's, else 2)")
    parser.add_argument("--scheduler", default=None,
                        help="Dask scheduler address (default: a LocalCluster)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--retry-failed", action="store_true",
                        help="run recorded failures again (default: they count as "
                             "finished)")
    parser.add_argument("--json", action="store_true", help=JSON_HELP)


def build_parser(required: bool = True) -> argparse.ArgumentParser:
    """The argument parser of the console script; ``required=False`` makes every
    option optional (to find the arguments no option takes)."""
    p = _Parser(prog="lambda-exu", description="Model, invert and control the flexible "
                "lambda manipulator: the paper's cases,\nend-effector feedback, sweeps "
                "and robustness studies (SI units throughout).", epilog=EPILOG,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--params", help="JSON file with model parameter overrides (partial, "
                                    "as written by ManipulatorParameters.to_json); "
                                    "sweeps and studies take params.* keys instead")
    p.add_argument("--plant", help="JSON file with plant overrides on top of the model "
                                   "(partial): what Exudyn simulates, unknown to the "
                                   "feedforward and the controllers")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="run the headline demonstration, results under --out")
    d.add_argument("--out", default="results",
                   help="folder for the results and plots (default: results)")
    d.add_argument("--json", action="store_true", help=JSON_HELP)
    d.set_defaults(func=_cmd_demo)

    m = sub.add_parser("modes", help="eigenfrequencies with movers locked at (s1, s2)")
    m.add_argument("--s1", type=float, required=required, help="mover 1 position [m]")
    m.add_argument("--s2", type=float, required=required, help="mover 2 position [m]")
    m.add_argument("--n", type=_positive_int, default=6, help="number of frequencies")
    m.add_argument("--load", type=float, default=0.0, help="extra load mass [kg]")
    m.add_argument("--plot", help="also plot f1..f3 over s1+s2 to this PNG")
    m.add_argument("--points", type=_at_least_two, default=25, help="poses of the plot")
    m.add_argument("--json", action="store_true", help=JSON_HELP)
    m.set_defaults(func=_cmd_modes)

    f = sub.add_parser("feedforward", help="precompute the feedforward of a trajectory")
    f.add_argument("--trajectory", required=required,
                   help="reference trajectory: line-0.5, line-2 or ellipse-2")
    f.add_argument("--model", choices=["rigid", "elastic"], default="elastic",
                   help="inversion model: algebraic rigid, or stable inversion of the "
                        "flexible model")
    f.add_argument("--dt", type=float, default=1e-3, help="grid spacing [s]")
    f.add_argument("--friction", action="store_true", help="add the rail friction")
    f.add_argument("--out", help="write the feedforward to this .npz")
    f.add_argument("--plot", help="plot s, v, F, i to this PNG")
    f.add_argument("--json", action="store_true", help=JSON_HELP)
    f.set_defaults(func=_cmd_feedforward)

    z = sub.add_parser("zero-dynamics",
                       help="eigenvalues of the linearised internal dynamics at rest")
    z.add_argument("--point", type=float, nargs=2, required=required, metavar=("X", "Y"),
                   help="end-effector position [m]")
    z.add_argument("--json", action="store_true", help=JSON_HELP)
    z.set_defaults(func=_cmd_zero_dynamics)

    c = sub.add_parser("simulate", help="closed-loop run of a Table 1 case",
                       epilog="--plant (before the command) makes the simulated plant "
                              "differ from the model.")
    _add_setting_options(c)
    c.add_argument("--match-p", action="store_true",
                   help="tune the LQR so that its largest mover correction equals the "
                        "P controller's on this run (the paper's rule; about 5 extra runs)")
    for option, what, example in (
            ("--estimator", "EstimatorSettings (feedback ee or observe)", "refresh_nis=inf"),
            ("--ee-design", "EEFeedbackDesign (feedback ee)", "hold_band=1e-4")):
        c.add_argument(option, action="append", metavar="FIELD=VALUE",
                       help=f"a field of {what}, e.g. {example} (none: the field's "
                            "default where it is None); repeatable")
    c.add_argument("--seeds", type=_positive_int, default=1,
                   help="runs with noise seeds seed..seed+N-1 (the paper reports means "
                        "of 3); the text shows the first seed's run and the mean")
    c.add_argument("--out", help="folder for run.npz, run.json, feedforward.npz and PNGs "
                   "(first seed; lambda_exu.Run.load reads it back) and, with --seeds, "
                   "score.json (the mean over the seeds)")
    c.add_argument("--json", action="store_true", help=JSON_HELP)
    c.set_defaults(func=_cmd_simulate)

    sc = sub.add_parser("schedule", help="curvature-controller design tables over s1+s2")
    sc.add_argument("--pcc", type=float, default=None,
                    help="P gain the LQR matches [m^2/s] (default: RunSettings' Pcc)")
    sc.add_argument("--trajectory", default="line-0.5",
                    help="trajectory whose feedforward sets the LQR's Bryson scales")
    sc.add_argument("--aggressiveness", type=float, default=None,
                    help="LQR velocity gain relative to the P controller's")
    sc.add_argument("--plot", default=None, help="plot Q11, Q21 over s1+s2 (Fig. 8)")
    sc.add_argument("--json", action="store_true", help=JSON_HELP)
    sc.set_defaults(func=_cmd_schedule)

    sw = sub.add_parser("sweep", help="run or resume a parameter sweep from a TOML spec")
    _add_study_options(sw, "sweep spec (TOML file)")
    sw.set_defaults(func=_cmd_sweep)

    rb = sub.add_parser("robustness", help="Monte Carlo and one-at-a-time study of plants "
                        "that differ from the model, from a TOML spec")
    _add_study_options(rb, "robustness spec (TOML; examples/robustness_line.toml)")
    rb.set_defaults(func=_cmd_robustness)

    rp = sub.add_parser("reproduce", help="the paper's experiments: figures, tables, REPORT")
    rp.add_argument("--out", default="results/paper",
                    help="folder for the figures, tables and REPORT.md (default: "
                         "results/paper)")
    rp.add_argument("--quick", action="store_true", help="one seed instead of three")
    rp.add_argument("--workers", type=_positive_int, default=None,
                    help="processes the runs are spread over (default: the cores, at "
                         "most 4); results do not depend on it")
    rp.add_argument("--no-model-error", action="store_true",
                    help="skip the section that re-checks the claims on a perturbed plant")
    rp.add_argument("--no-beyond", action="store_true",
                    help="skip the section comparing end-effector feedback with "
                         "curvature control (about half the runs)")
    rp.add_argument("--json", action="store_true", help=JSON_HELP)
    rp.set_defaults(func=_cmd_reproduce)

    an = sub.add_parser("animate", help="animate a closed-loop run (GIF, or MP4 with "
                        "ffmpeg): linkage, bent link, E trace, error")
    an.add_argument("--run", help="run folder written by simulate --out (run.npz)")
    an.add_argument("--case", type=int, choices=[1, 2, 3, 4],
                    help="simulate this Table 1 case instead of reading --run")
    an.add_argument("--trajectory", help="line-0.5, line-2 or ellipse-2 (with --case)")
    an.add_argument("--load", type=float, default=None,
                    help="extra load at 0.98 m [kg] (default 0; not with --run)")
    an.add_argument("--out", help="output .gif / .mp4 (default: animation.gif in the run "
                    "folder, or under results/)")
    an.add_argument("--fps", type=float, default=25.0, help="frames per second")
    an.add_argument("--speed", type=float, default=1.0,
                    help="simulated seconds per second of animation (0.25: slow motion)")
    an.add_argument("--magnification", type=float, default=None,
                    help="factor on the link's bending (default: automatic, shown)")
    an.add_argument("--snapshot", type=float, default=None, metavar="T",
                    help="write a still PNG at time T [s] instead of an animation")
    an.set_defaults(func=_cmd_animate)

    ws = sub.add_parser("workspace", help="workspace figure: reachable region coloured by "
                        "the free-mover f1, stroke, toggle, trajectories")
    ws.add_argument("--plot", default="results/workspace.png", help="output PNG")
    ws.add_argument("--path", help="extra E path to draw, 'x,y;x,y;...' [m]")
    ws.set_defaults(func=_cmd_workspace)
    return p


def _fail(args, kind: str, message: str, code: int) -> int:
    if getattr(args, "json", False):
        _print_json({"error": message, "kind": kind, "exit_code": code})
    else:
        print(f"lambda-exu: {'error' if code == 2 else 'failed'}: {message}",
              file=sys.stderr)
    return code


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"lambda-exu: warning: {message}", file=sys.stderr if file is None else file)


def _stray_arguments(argv: list[str]) -> list[str]:
    """The arguments no option takes (e.g. ``modes 5 5`` for ``--s1 5 --s2 5``), which
    argparse reports only once the required options are given."""
    try:
        return build_parser(required=False).parse_known_args(argv)[1]
    except _UsageError:
        return []


def _unknown_global_option(argv: list[str]) -> str | None:
    """The first option before the command that the top level does not take
    (``--param``): argparse then reports its value as an invalid command."""
    i = 0
    while i < len(argv) and argv[i].startswith("-"):
        name = argv[i].split("=")[0]
        if name in GLOBAL_OPTIONS:
            i += 1 if "=" in argv[i] else 2
        elif name in ("-h", "--help"):
            i += 1
        else:
            return name
    return None


def _subparser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[command]


def _command_of(argv: list[str], parser: argparse.ArgumentParser) -> str | None:
    """The command in ``argv`` (simulate, sweep, ...): the first argument that names
    one of ``parser``'s and is not the value of a global option (``--params sweep``)."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    after_option = False
    for arg in argv:
        if arg in sub.choices and not after_option:
            return arg
        after_option = arg in GLOBAL_OPTIONS
    return None


def _join_negative_paths(argv: list[str], command: str | None) -> list[str]:
    """``--path "-0.6,-0.5;..."`` as ``--path=-0.6,-0.5;...``: the reachable points lie
    at negative coordinates, and argparse takes a value that starts with '-' for an
    option (it knows negative numbers, not lists of them)."""
    if command != "workspace":  # the only command with --path
        return argv
    out: list[str] = []
    for arg in argv:
        if out and out[-1] == "--path" and arg.startswith("-") and "," in arg:
            out[-1] = f"--path={arg}"
        else:
            out.append(arg)
    return out


def _say_compiling() -> None:
    print("lambda-exu: compiling the online loop's kernels (once per installation, "
          "some 30-45 s)...", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    """Run the console script; returns the exit code (see ``EXIT_CODES``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    command = _command_of(argv, parser)
    argv = _join_negative_paths(argv, command)
    try:
        args = parser.parse_args(argv)
    except _UsageError as err:
        message = str(err)
        if "arguments are required" in message:  # argparse names strays only after
            stray = _stray_arguments(argv)
            if stray:
                message = f"unrecognized arguments: {' '.join(stray)}; {message}"
        # argparse takes them before the command: unrecognised, they came after it
        misplaced = [o for o in GLOBAL_OPTIONS if o in argv[1:] and o in message] \
            if "unrecognized arguments" in message else []
        if misplaced:
            message += (f"; {misplaced[0]} goes before the command: lambda-exu "
                        f"{misplaced[0]} FILE <command> ...")
        if command and "unrecognized arguments" in message:
            # the top-level parser reports a command's strays: point to its own help
            message = message.replace("(see lambda-exu --help)",
                                      f"(see lambda-exu {command} --help)")
        # one before the command: argparse takes its value for the command, or reports
        # it as the command's
        stray = _unknown_global_option(argv) if any(
            m in message for m in ("invalid choice", "unrecognized", "required")) else None
        if stray and command and \
                stray in _subparser(parser, command)._option_string_actions:
            message = (f"unrecognized arguments: {stray} before the command; an option of "
                       f"{command}, it goes after it: lambda-exu {command} {stray} ... "
                       f"(see lambda-exu {command} --help)")
        elif stray:
            message = (f"unrecognized arguments: {stray} (see lambda-exu --help); before "
                       f"the command: {', '.join(GLOBAL_OPTIONS)}")
        return _fail(argparse.Namespace(json="--json" in argv), "usage", message, 2)
    try:
        if args.params and args.command in SPEC_COMMANDS:
            raise InputError(f"--params does not apply to {args.command!r}: its model is "
                             "the spec's (params.<group>.<field> keys in [base], [grid] "
                             "or [[list]])")
        if args.plant and args.command not in PLANT_COMMANDS:
            raise InputError(f"--plant applies to {' and '.join(PLANT_COMMANDS)} only, not "
                             f"{args.command!r} (sweeps and studies take plant.* keys)")
        from ._jit import compile_notice  # after parsing: --help does not load numba

        with warnings.catch_warnings(), compile_notice(_say_compiling):
            # the toolkit's warnings (a cache not written, a sweep mixing versions)
            # as one line each, like its errors
            warnings.showwarning = _show_warning
            return args.func(args)
    except KeyboardInterrupt:
        return _fail(args, "interrupted", "interrupted by the user", 130)
    except SweepInterrupted as err:
        return _fail(args, "interrupted", str(err), 130)
    except BrokenPipeError:  # the reader of stdout went away (e.g. ``| head``)
        sys.stdout = open(os.devnull, "w")
        return 0
    except ValueError as err:  # bad input (ParameterError and its kinds are ValueErrors)
        return _fail(args, type(err).__name__, str(err), 2)
    except OSError as err:  # files named in a spec, full disks, ...
        name = f" {err.filename!r}" if err.filename else ""
        return _fail(args, "OSError", f"{err.strerror or err}{name}", 2)
    except (InversionError, LambdaExuError, RuntimeError) as err:
        return _fail(args, type(err).__name__, str(err).strip().splitlines()[0], 3)


if __name__ == "__main__":
    sys.exit(main())

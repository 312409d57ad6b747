"""Command-line interface: ``lambda-exu <command> ...``."""

from __future__ import annotations

import argparse
import json
import sys

from .models.parameters import ManipulatorParameters


def _params(args) -> ManipulatorParameters:
    if getattr(args, "params", None):
        with open(args.params) as f:
            return ManipulatorParameters.from_json(f.read())
    return ManipulatorParameters()


def _cmd_demo(args) -> int:
    from .experiments.demo import run_demo

    summary = run_demo(args.out, _params(args), progress=not args.json)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print("line-0.5, closed loop with drive control (ideal measurement):")
        for r in summary["rows"]:
            print(f"  case {r['case']} ({r['feedforward']} feedforward): e_rms "
                  f"{r['e_rms_mm']:.3f} mm, e_max {r['e_max_mm']:.3f} mm")
        print(f"results under {args.out}/")
    return 0


def _cmd_modes(args) -> int:
    import numpy as np

    from .models import kinematics
    from .models.linear import (feasible_sum_range, free_frequencies_over_stroke,
                                frequencies_over_stroke, linearize)

    params = _params(args)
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
        print(json.dumps(out))
    else:
        print("locked-mover eigenfrequencies [Hz]: " + ", ".join(f"{x:.3f}" for x in f))
    return 0


def _cmd_feedforward(args) -> int:
    from .inversion.elastic import elastic_feedforward
    from .inversion.rigid import rigid_feedforward

    params = _params(args)
    invert = rigid_feedforward if args.model == "rigid" else elastic_feedforward
    ff = invert(params, args.trajectory, dt=args.dt, friction=args.friction)
    if args.out:
        ff.save(args.out)
    if args.plot:
        ff.plot(args.plot)
    summary = {"trajectory": ff.trajectory, "model": ff.model, "dt": args.dt,
               "peak": ff.peaks(), "out": args.out}
    if "bvp" in ff.meta:
        summary["bvp"] = ff.meta["bvp"]
    if args.json:
        print(json.dumps(summary))
    else:
        pk = summary["peak"]
        print(f"{ff.model} feedforward of {ff.trajectory}: peak |s| {pk['s']} m, "
              f"|v| {pk['v']} m/s, |F| {pk['F']} N, |i| {pk['i']} A")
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
        print(json.dumps(out))
    else:
        print(f"internal dynamics at E = {tuple(args.point)} m (1/s):")
        for e in ev:
            print(f"  {e.real:10.2f} {e.imag:+10.2f}j" + ("   unstable" if e.real > 0 else ""))
    return 0


def _cmd_simulate(args) -> int:
    from .controllers.closed_loop import simulate

    from .experiments.scoring import score

    from .controllers.curvature import HIGH_PASS, LQR_AGGRESSIVENESS

    params = _params(args)
    high_pass = HIGH_PASS if args.high_pass is None else args.high_pass
    match = None
    aggressiveness = LQR_AGGRESSIVENESS if args.aggressiveness is None else args.aggressiveness
    if args.match_p:
        if args.curvature != "lqr":
            raise ValueError("--match-p tunes the LQR: use it with --curvature lqr")
        from .controllers.tuning import match_lqr_corrections

        match = match_lqr_corrections(params, args.trajectory, args.load, args.pcc,
                                      high_pass=high_pass)
        aggressiveness = match.aggressiveness
    runs = [simulate(args.case, args.trajectory, load=args.load, params=params,
                     measure=args.measure, seed=seed, curvature=args.curvature,
                     Pcc=args.pcc, aggressiveness=aggressiveness,
                     high_pass=high_pass)
            for seed in range(args.seeds)]
    run = runs[0]
    if args.out:
        run.save(args.out)
    m = dict(run.metrics)
    if match is not None:
        m["lqr_match"] = match.__dict__
    if len(runs) > 1:
        m["score"] = score(runs)
    if args.json:
        print(json.dumps(dict(m, case=args.case, trajectory=args.trajectory,
                              load=args.load, out=args.out)))
    else:
        print(f"case {args.case}, {args.trajectory}, load {args.load} kg: e_rms "
              f"{m['e_rms'] * 1e3:.3f} mm, e_max {m['e_max'] * 1e3:.3f} mm; mover e_rms "
              f"{m['mover_e_rms'][0] * 1e6:.1f} / {m['mover_e_rms'][1] * 1e6:.1f} um")
    return 0


def _cmd_schedule(args) -> int:
    from .controllers.curvature import (LQR_AGGRESSIVENESS, curvature_schedule,
                                        design_mode, state_maxima)
    from .experiments.cache import feedforward
    from .models.kinematics import toggle_sum

    params = _params(args)
    # the LQR's Bryson scales come from the trajectory it tracks
    x_max = state_maxima(design_mode(params), feedforward(params, args.trajectory, "elastic"))
    aggressiveness = LQR_AGGRESSIVENESS if args.aggressiveness is None else args.aggressiveness
    sched = curvature_schedule(params, x_max, args.pcc, aggressiveness)
    table = dict(sched.as_table(), trajectory=args.trajectory,
                 aggressiveness=aggressiveness)
    if args.plot:
        from .plotting import plot_schedule

        plot_schedule(sched.mode, toggle_sum(params), args.plot)
        table["plot"] = args.plot
    if args.json:
        print(json.dumps(table))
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
                        scheduler=args.scheduler, progress=not args.quiet)
    print(summary)
    return 1 if summary.failed else 0


def _cmd_reproduce(args) -> int:
    from .experiments.paper import reproduce

    out = reproduce(args.out, quick=args.quick, params=_params(args))
    print(f"report {out['report']}; {len(out['figures'])} figures, {len(out['tables'])} "
          f"tables under {args.out}")
    return 0


def _cmd_animate(args) -> int:
    import time
    from pathlib import Path

    from .visual.mechanism import RunRecord, animate_run, snapshot

    magnification = "auto" if args.magnification is None else args.magnification
    if args.run:
        if args.case is not None or args.trajectory is not None:
            raise ValueError("give either --run DIR or --case/--trajectory, not both")
        record = RunRecord.load(args.run)
        default = Path(args.run) / "animation.gif"
    else:
        from .controllers.closed_loop import simulate

        if args.case is None or args.trajectory is None:
            raise ValueError("give --run DIR (a folder written by simulate --out) or "
                             "both --case N and --trajectory T")
        t0 = time.perf_counter()
        print(f"simulating case {args.case} on {args.trajectory}, load {args.load:g} kg "
              "...", flush=True)
        run = simulate(args.case, args.trajectory, load=args.load, params=_params(args))
        print(f"  done in {time.perf_counter() - t0:.1f} s")
        record = RunRecord.from_run(run)
        load = f"-load{args.load:g}" if args.load else ""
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

    params = _params(args)
    user = {"user path": parse_path(args.path)} if args.path else None
    out = plot_workspace(params, args.plot, user, progress=True)
    print(f"workspace figure: {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lambda-exu", description=__doc__)
    p.add_argument("--params", help="JSON file with parameter overrides")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="run the headline demonstration, results under --out")
    d.add_argument("--out", default="results")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=_cmd_demo)

    m = sub.add_parser("modes", help="eigenfrequencies with movers locked at (s1, s2)")
    m.add_argument("--s1", type=float, required=True, help="mover 1 position [m]")
    m.add_argument("--s2", type=float, required=True, help="mover 2 position [m]")
    m.add_argument("--n", type=int, default=6, help="number of frequencies")
    m.add_argument("--load", type=float, default=0.0, help="extra load mass [kg]")
    m.add_argument("--plot", help="also plot f1..f3 over s1+s2 to this PNG")
    m.add_argument("--points", type=int, default=25, help="poses of the plot")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=_cmd_modes)

    f = sub.add_parser("feedforward", help="precompute the feedforward of a trajectory")
    f.add_argument("--trajectory", required=True,
                   help="reference trajectory: line-0.5, line-2 or ellipse-2")
    f.add_argument("--model", choices=["rigid", "elastic"], default="elastic",
                   help="inversion model: algebraic rigid, or stable inversion of the "
                        "flexible model")
    f.add_argument("--dt", type=float, default=1e-3, help="grid spacing [s]")
    f.add_argument("--friction", action="store_true", help="add the rail friction")
    f.add_argument("--out", help="write the feedforward to this .npz")
    f.add_argument("--plot", help="plot s, v, F, i to this PNG")
    f.add_argument("--json", action="store_true")
    f.set_defaults(func=_cmd_feedforward)

    z = sub.add_parser("zero-dynamics",
                       help="eigenvalues of the linearised internal dynamics at rest")
    z.add_argument("--point", type=float, nargs=2, required=True, metavar=("X", "Y"),
                   help="end-effector position [m]")
    z.add_argument("--json", action="store_true")
    z.set_defaults(func=_cmd_zero_dynamics)

    c = sub.add_parser("simulate", help="closed-loop run of a Table 1 case")
    c.add_argument("--case", type=int, default=1, choices=[1, 2, 3, 4])
    c.add_argument("--trajectory", default="line-0.5",
                   help="line-0.5, line-2 or ellipse-2")
    c.add_argument("--load", type=float, default=0.0, help="extra load at 0.98 m [kg]")
    c.add_argument("--curvature", choices=["off", "p", "lqr"], default="off",
                   help="curvature control on top of the drives")
    c.add_argument("--pcc", type=float, default=1.0, help="P curvature gain [m^2/s]")
    c.add_argument("--aggressiveness", type=float, default=None,
                   help="LQR velocity gain relative to the P controller's (default: "
                        "matched to P's largest correction on the loaded line-0.5)")
    c.add_argument("--high-pass", type=float, default=None,
                   help="corner of the curvature corrections' drift high-pass [Hz] "
                        "(default: lambda_exu.controllers.curvature.HIGH_PASS)")
    c.add_argument("--match-p", action="store_true",
                   help="tune the LQR so that its largest mover correction equals the "
                        "P controller's on this run (the paper's rule; about 5 extra runs)")
    c.add_argument("--measure", choices=["ideal", "camera"], default="ideal",
                   help="how E is measured for e_rms / e_max")
    c.add_argument("--seeds", type=int, default=1,
                   help="runs with noise seeds 0..N-1 (the paper reports means of 3)")
    c.add_argument("--out", help="folder for run.npz, run.json and PNGs (first seed)")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=_cmd_simulate)

    sc = sub.add_parser("schedule", help="curvature-controller design tables over s1+s2")
    sc.add_argument("--pcc", type=float, default=1.0, help="P gain the LQR matches")
    sc.add_argument("--trajectory", default="line-0.5",
                    help="trajectory whose feedforward sets the LQR's Bryson scales")
    sc.add_argument("--aggressiveness", type=float, default=None,
                    help="LQR velocity gain relative to the P controller's")
    sc.add_argument("--plot", default=None, help="plot Q11, Q21 over s1+s2 (Fig. 8)")
    sc.add_argument("--json", action="store_true")
    sc.set_defaults(func=_cmd_schedule)

    sw = sub.add_parser("sweep", help="run or resume a parameter sweep from a TOML spec")
    sw.add_argument("spec", help="sweep spec (TOML)")
    sw.add_argument("--backend", choices=["serial", "processes", "dask"], default=None)
    sw.add_argument("--workers", type=int, default=None)
    sw.add_argument("--scheduler", default=None,
                    help="Dask scheduler address (default: a LocalCluster)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=_cmd_sweep)

    rp = sub.add_parser("reproduce", help="the paper's experiments: figures, tables, REPORT")
    rp.add_argument("--out", default="results/paper")
    rp.add_argument("--quick", action="store_true", help="one seed instead of three")
    rp.set_defaults(func=_cmd_reproduce)

    an = sub.add_parser("animate", help="animate a closed-loop run (GIF, or MP4 with "
                        "ffmpeg): linkage, bent link, E trace, error")
    an.add_argument("--run", help="run folder written by simulate --out (run.npz)")
    an.add_argument("--case", type=int, choices=[1, 2, 3, 4],
                    help="simulate this Table 1 case instead of reading --run")
    an.add_argument("--trajectory", help="line-0.5, line-2 or ellipse-2 (with --case)")
    an.add_argument("--load", type=float, default=0.0, help="extra load at 0.98 m [kg]")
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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as err:  # bad input: a clear message, no traceback
        print(f"lambda-exu: error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # a solver that did not converge, with its diagnostics
        print(f"lambda-exu: failed: {err}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())

"""The headline demonstration, and the example mover motion used by the model checks."""

from __future__ import annotations

import time
from pathlib import Path

from ..inversion.trajectories import rest_to_rest
from ..models import kinematics
from ..models.parameters import ManipulatorParameters
from .. import plotting as plots

__all__ = ["example_mover_motion", "headline_figure", "run_demo"]


def example_mover_motion(params: ManipulatorParameters, stroke: float = 0.05,
                         t0: float = 0.2, T: float = 0.5):
    """Start pose (E at the damping pose, (-0.6, -0.5)) and a rest-to-rest motion of
    mover 1, mover 2 at rest; it changes s1 + s2 and so bends the long link.

    Parameters
    ----------
    params : ManipulatorParameters
    stroke : float
        Travel of mover 1 [m].
    t0 : float
        Start of the motion [s].
    T : float
        Duration of the motion [s].

    Returns
    -------
    s0 : (float, float)
        Initial mover positions [m].
    motion : callable
        ``motion(t) -> (s1, s2)`` [m].
    """
    pose = kinematics.inverse(params, params.long_link.damping_pose)
    s0 = (float(pose.s1), float(pose.s2))

    def motion(t):
        return s0[0] + stroke * rest_to_rest((t - t0) / T)[0], s0[1]
    return s0, motion


def headline_figure(elastic, rigid, path: str | Path | None, **kw):
    """The demo's figure: E paths (deviation magnified) and |E - E_d| over time of an
    elastic-feedforward and a rigid-feedforward run of the same trajectory; the title
    states their e_max and its ratio.

    Parameters
    ----------
    elastic, rigid : Run
        Case 1 and case 4 runs of one trajectory.
    path : path or None
        PNG to write; None returns the open figure.
    **kw
        Passed to :func:`lambda_exu.plotting.plot_headline` (``magnification``).
    """
    from ..inversion.trajectories import get_trajectory

    name = elastic.meta["trajectory"]
    e1, e4 = elastic.metrics.e_max, rigid.metrics.e_max
    title = (f"{name} in closed loop: elastic feedforward (case 1) vs rigid feedforward "
             f"(case 4)\ne_max during the motion and 0.5 s after: {e1 * 1e3:.3g} mm vs "
             f"{e4 * 1e3:.3g} mm ({e4 / e1:.0f}x larger with the rigid model)")
    return plots.plot_headline({"case 1: elastic feedforward": elastic,
                                "case 4: rigid feedforward": rigid}, title, path,
                               window=get_trajectory(name).window, **kw)


def run_demo(out_dir: str | Path = "results", params: ManipulatorParameters | None = None,
             progress: bool = True) -> dict:
    """The headline experiment: line-0.5 with elastic (case 1) and rigid (case 4)
    feedforward, closed loop with drive control.

    Writes ``demo_case1/`` and ``demo_case4/`` (npz, json, PNGs), ``demo_paths.png``
    (the headline figure: paths with the deviation magnified next to |E - E_d| over
    time) and ``demo_table.csv`` / ``demo.json`` under ``out_dir`` and returns the
    summary.

    Parameters
    ----------
    out_dir : path
        Folder for the results.
    params : ManipulatorParameters, optional
        Default: the reference rig.
    progress : bool
        Print each step and its wall time on stdout.
    """
    from ..controllers.closed_loop import RUN_FILES, run_closed_loop
    from ..inversion.cache import cache_path, cached_feedforward
    from ..storage import to_json, write_csv_atomic, write_text_atomic

    def step(what, fn):
        if progress:
            print(f"{what} ...", end=" ", flush=True)
        t0 = time.perf_counter()
        value = fn()
        if progress:
            print(f"{time.perf_counter() - t0:.1f} s", flush=True)
        return value

    params = ManipulatorParameters() if params is None else params
    out = Path(out_dir)
    name = "line-0.5"
    runs = {}
    for case, model in ((1, "elastic"), (4, "rigid")):
        how = "stable inversion of the flexible model" if model == "elastic" \
            else "algebraic rigid inversion"
        source = ("read from the disk cache" if cache_path(params, name, model).exists()
                  else f"{how}, then cached on disk")
        ff = step(f"{model} feedforward of {name} ({source})",
                  lambda: cached_feedforward(params, name, model))
        runs[case] = step(f"case {case}: closed loop with drive control, {model} "
                          "feedforward", lambda: run_closed_loop(
                              case=case, trajectory=name, params=params, feedforward=ff))
        step(f"  saving {out / f'demo_case{case}'}",
             lambda: runs[case].save(out / f"demo_case{case}"))
    step(f"headline figure {out / 'demo_paths.png'}",
         lambda: headline_figure(runs[1], runs[4], out / "demo_paths.png"))
    # SI units, as every JSON the toolkit writes
    rows = [{"case": c, "feedforward": r.ff.model, "e_rms": r.metrics.e_rms,
             "e_max": r.metrics.e_max, "mover_e_rms_1": r.metrics.mover_e_rms[0],
             "mover_e_rms_2": r.metrics.mover_e_rms[1]}
            for c, r in runs.items()]
    write_csv_atomic(out / "demo_table.csv", rows)
    summary = {"trajectory": name, "rows": rows,
               "files": ["demo_paths.png", "demo_table.csv"]
               + [f"demo_case{c}/{name}" for c in runs for name in RUN_FILES + plots.RUN_PLOTS]}
    write_text_atomic(out / "demo.json", to_json(summary, indent=2))
    return summary

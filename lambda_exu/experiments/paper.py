"""Reproduce the paper's experiments in simulation (figures, tables, REPORT.md).

Figure numbers follow the paper. Measured quantities use the camera emulation; each
bar is the mean of the seeds (three by default) with the spread as error bars. Runs
without curvature control are deterministic, so they are simulated once and measured
with every seed; curvature control sees seeded gauge noise and is simulated per seed.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..exceptions import ParameterError
from .. import plotting
from ..controllers.closed_loop import Run, camera_error, error_metrics, run_closed_loop, \
    tracking_window
from ..controllers.curvature import design_mode
from ..controllers.tuning import match_lqr_corrections
from ..inversion.replay import path_error
from ..inversion.trajectories import TRAJECTORY_NAMES, get_trajectory
from ..models.assembly import build_model
from ..models.kinematics import toggle_sum
from ..models.parameters import ManipulatorParameters
from ..models.simulation import integrate
from ..storage import versions, write_csv_atomic, write_text_atomic
from ..inversion.cache import cached_feedforward
from ._pool import Pool as _Pool
from .scoring import DEFAULT_SEEDS

__all__ = ["reproduce", "replay_movers", "write_figures", "write_report", "ReportSection",
           "Claim", "claims", "model_error_section", "model_error_plant",
           "MODEL_ERROR_STIFFNESS",
           "figure_markdown", "FIGURE_CAPTIONS", "CASES", "AGGRESSIVE_LQR"]

CASES = (1, 2, 3, 4)
#: LQR aggressiveness of the ellipse experiment (velocity gain 3x the P controller's)
AGGRESSIVE_LQR = 3.0


def _camera_scores(params, run: Run, seeds) -> dict:
    traj = get_trajectory(run.meta["trajectory"])
    window = tracking_window(traj)
    vals = [error_metrics(run.t, camera_error(params, traj, run.result, run.E_desired,
                                              np.random.default_rng(s)), window)
            for s in seeds]
    rms = np.array([v["rms"] for v in vals])
    mx = np.array([v["max"] for v in vals])
    return {"e_rms": rms.mean(), "e_rms_std": rms.std(), "e_max": mx.mean(),
            "e_max_std": mx.std()}


def replay_movers(plant: ManipulatorParameters, run: Run) -> dict:
    """rms and max of the E error when the closed-loop mover trajectories are
    prescribed on the plant (the paper's Fig. 5: what the mover accuracy alone gives).

    Parameters
    ----------
    plant : ManipulatorParameters
        The link the mover motion is replayed on (the run's plant).
    run : Run
        A closed-loop run.
    """
    s = run.result.s
    t = run.t

    def motion(tt):
        return float(np.interp(tt, t, s[:, 0])), float(np.interp(tt, t, s[:, 1]))
    model = build_model(plant, s0=(float(s[0, 0]), float(s[0, 1])), motion=motion)
    res = integrate(model, float(t[-1]), float(t[1] - t[0]))
    window = tracking_window(get_trajectory(run.meta["trajectory"]))
    return error_metrics(res.t, path_error(res, run.ff), window)


#: the perturbed plant of the report's "under model error" section: the link's Young's
#: modulus this factor times the model's (5 % stiffer: one standard deviation of the
#: robustness example, and the parameter the elastic feedforward is most sensitive to)
MODEL_ERROR_STIFFNESS = 1.05


def model_error_plant(params: ManipulatorParameters) -> ManipulatorParameters:
    """The plant of the report's "under model error" section (``MODEL_ERROR_STIFFNESS``).

    Parameters
    ----------
    params : ManipulatorParameters
        The model.
    """
    E = params.long_link.youngs_modulus
    return params.updated({"long_link": {"youngs_modulus": MODEL_ERROR_STIFFNESS * E}})


def _table1_job(params, plant, case: int, name: str, seeds) -> tuple:
    ff = cached_feedforward(params, name, "rigid" if case == 4 else "elastic")
    run = run_closed_loop(case=case, trajectory=name, params=params, plant=plant,
                          feedforward=ff)
    return run, _camera_scores(plant, run, seeds), replay_movers(plant, run)


def _curvature_job(params, plant, name: str, load: float, cc: str, aggressiveness,
                   seed: int) -> Run:
    lqr = {"aggressiveness": aggressiveness} if cc == "lqr" else {}
    return run_closed_loop(case=1, trajectory=name, load=load, params=params, plant=plant,
                           feedforward=cached_feedforward(params, name, "elastic"),
                           curvature=cc, measure="camera", seed=seed, **lqr)


#: curvature control of :func:`_curvature_job` -> the same run's label in
#: ``beyond.CONTROLLERS`` (not the LQR: the curvature experiments use the matched
#: aggressiveness on line-0.5 and ``AGGRESSIVE_LQR`` on the ellipse)
_SAME_AS_BEYOND = {"off": "off", "p": "P"}


def _beyond_runs(exact: dict, seeds) -> dict:
    """The exact plant's curvature-control runs that the section "Beyond the paper"
    would make again, keyed as :func:`~lambda_exu.experiments.beyond.beyond_the_paper`
    takes them."""
    return {(name, m_load, _SAME_AS_BEYOND[c], seed): run
            for (name, m_load, c), rs in exact["curvature_runs"].items()
            if c in _SAME_AS_BEYOND for seed, run in zip(seeds, rs)}


def _experiments(params, plant, seeds, pool: _Pool, match_aggressiveness, progress: bool,
                 label: str) -> dict:
    """Every run of the report on one plant: Table 1 cases with camera scores and
    replays, curvature control with and without the load."""
    load = params.extra_load.mass  # the paper's section 4.2 load
    t1_jobs = [(case, name) for name in TRAJECTORY_NAMES for case in CASES]
    t1 = pool.submit([(_table1_job, (params, plant, c, n, seeds)) for c, n in t1_jobs])
    cc_jobs = [(name, m_load, cc, s) for name, m_load in
               (("line-0.5", load), ("line-0.5", 0.0), ("ellipse-2", 0.0))
               for cc in ("off", "p", "lqr") for s in seeds]
    aggr = match_aggressiveness() if callable(match_aggressiveness) else match_aggressiveness
    cc = pool.submit([(_curvature_job, (params, plant, name, m_load, c,
                                        AGGRESSIVE_LQR if name == "ellipse-2" else aggr, s))
                      for name, m_load, c, s in cc_jobs])
    runs, table1, fig5, fig6 = {}, [], [], []
    for (case, name), fut in tqdm(list(zip(t1_jobs, t1)), desc=f"Table 1 cases{label}",
                                  disable=not progress):
        run, sc, rep = fut.result()
        runs[case, name] = run
        table1.append({"trajectory": name, "case": case, **sc,
                       "ideal_e_rms": run.metrics.e_rms, "ideal_e_max": run.metrics.e_max})
        fig5.append({"trajectory": name, "case": case, "e_rms": rep["rms"],
                     "e_max": rep["max"]})
        if case in (1, 2, 3):
            me = run.metrics.mover_e_rms
            fig6.append({"trajectory": name, "case": case, "mover1_e_rms": me[0],
                         "mover2_e_rms": me[1]})
    cc_runs: dict = {}
    for (name, m_load, c, _), fut in tqdm(list(zip(cc_jobs, cc)),
                                          desc=f"curvature control{label}",
                                          disable=not progress):
        cc_runs.setdefault((name, m_load, c), []).append(fut.result())
    fig11 = []
    for (name, m_load, c), rs in cc_runs.items():
        e_rms = np.array([r.metrics.e_rms for r in rs])
        e_max = np.array([r.metrics.e_max for r in rs])
        fig11.append({"trajectory": name, "load": m_load, "curvature": c,
                      "e_rms": e_rms.mean(), "e_rms_std": e_rms.std(),
                      "e_max": e_max.mean(), "e_max_std": e_max.std(),
                      "end_overshoot": np.mean([r.metrics.end_overshoot for r in rs]),
                      "ideal_e_rms": np.mean([r.metrics.ideal_e_rms for r in rs]),
                      "ideal_e_max": np.mean([r.metrics.ideal_e_max for r in rs]),
                      "settling_time": rs[0].metrics.curvature_settling_time,
                      "settled": rs[0].metrics.curvature_settled,
                      "kappa_max": rs[0].metrics.kappa_max})
    loaded = {c: cc_runs["line-0.5", load, c][0] for c in ("off", "p", "lqr")}
    return {"runs": runs, "table1": table1, "fig5": fig5, "fig6": fig6, "fig11": fig11,
            "loaded": loaded, "curvature_runs": cc_runs}


def reproduce(out: str | os.PathLike = "results/paper", quick: bool = False,
              params: ManipulatorParameters | None = None, progress: bool = True,
              workers: int | None = None, model_error: bool = True,
              beyond: bool = True) -> dict:
    """Run all experiments and write figures (PNG), tables (CSV) and REPORT.md.

    Parameters
    ----------
    out : path
        Folder of the results.
    quick : bool
        One seed (instead of three); everything else is produced the same way.
    params : ManipulatorParameters, optional
        Default: the reference rig.
    progress : bool
        Progress bars of the experiments.
    workers : int, optional
        Processes the runs are spread over; default the cores (at most 4). Results
        are the same for any number.
    model_error : bool
        Also re-check the claims on the perturbed plant of :func:`model_error_plant`
        (the report's "under model error" section).
    beyond : bool
        Also compare end-effector feedback with curvature control over loads and
        trajectories (the report's "beyond the paper" section,
        :func:`~lambda_exu.experiments.beyond.beyond_the_paper`).

    Returns
    -------
    dict
        ``figures`` (paths, the GIFs included), ``report``, ``tables``.
    """
    params = ManipulatorParameters() if params is None else params
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = DEFAULT_SEEDS[:1] if quick else DEFAULT_SEEDS
    workers = min(os.cpu_count() or 1, 4) if workers is None else int(workers)
    if workers < 1:
        raise ParameterError(f"workers = {workers!r}; allowed: >= 1")
    jobs = [(name, model) for name in TRAJECTORY_NAMES for model in ("elastic", "rigid")]
    # computed before the workers fork, so they inherit the feedforwards and the link
    for name, model in tqdm(jobs, desc="feedforward", disable=not progress):
        cached_feedforward(params, name, model)
    load = params.extra_load.mass
    match = None

    def matched() -> float:
        nonlocal match
        # the LQR tuned on the loaded line to the P controller's largest correction
        # (the paper's rule), while the workers run the jobs that do not need it
        match = match_lqr_corrections(params, "line-0.5", load=load, progress=progress,
                                      feedforward=cached_feedforward(params, "line-0.5",
                                                                     "elastic"))
        return match.aggressiveness

    pool = _Pool(workers)
    try:
        exact = _experiments(params, params, seeds, pool, matched, progress, "")
        perturbed = None
        if model_error:
            perturbed = _experiments(params, model_error_plant(params), seeds, pool,
                                     match.aggressiveness, progress, " (model error)")
        beyond_result = None
        if beyond:
            from .beyond import beyond_the_paper

            beyond_result = beyond_the_paper(out, params, seeds=seeds, pool=pool,
                                             runs=_beyond_runs(exact, seeds))
    finally:
        pool.close()
    write_csv_atomic(out / "table1_fig4.csv", exact["table1"])
    write_csv_atomic(out / "fig5_replayed_movers.csv", exact["fig5"])
    write_csv_atomic(out / "fig6_mover_errors.csv", exact["fig6"])
    write_csv_atomic(out / "fig11_curvature_control.csv", exact["fig11"])
    sections = []
    if perturbed is not None:
        for name in ("table1_fig4", "fig5_replayed_movers", "fig6_mover_errors",
                     "fig11_curvature_control"):
            key = name.split("_")[0]
            write_csv_atomic(out / f"model_error_{name}.csv", perturbed[key])
        sections.append(model_error_section(exact, perturbed, params))
    if beyond_result is not None:
        from .beyond import beyond_section

        sections.append(beyond_section(beyond_result))
    figures = write_figures(out, params, exact["runs"], exact["table1"], exact["fig5"],
                            exact["fig6"], exact["fig11"], exact["loaded"], len(seeds))
    report = write_report(out, exact["table1"], exact["fig5"], exact["fig6"],
                          exact["fig11"], seeds, params, match, figures=figures,
                          extra_sections=sections)
    return {"figures": [str(f) for f in figures.values()], "report": str(report),
            "tables": sorted(str(p) for p in out.glob("*.csv"))}


def model_error_section(exact: dict, perturbed: dict, params: ManipulatorParameters
                        ) -> "ReportSection":
    """The claims re-checked on the perturbed plant, next to the exact plant's.

    Parameters
    ----------
    exact, perturbed : dict
        Rows (``table1``, ``fig5``, ``fig6``, ``fig11``) of the exact and the perturbed
        plant.
    params : ManipulatorParameters
        The model.
    """
    mm = 1e3
    a = claims(exact["table1"], exact["fig5"], exact["fig6"], exact["fig11"], params)
    b = claims(perturbed["table1"], perturbed["fig5"], perturbed["fig6"],
               perturbed["fig11"], params)
    verdict = {True: "agrees", False: "does not agree"}
    changed = sum(x.ok != y.ok for x, y in zip(a, b))
    plant = model_error_plant(params)
    lines = [f"The same experiments on a plant that differs from the model: the long link "
             f"{(MODEL_ERROR_STIFFNESS - 1) * 100:.0f} % stiffer (Young's modulus "
             f"{plant.long_link.youngs_modulus / 1e9:.4g} instead of "
             f"{params.long_link.youngs_modulus / 1e9:.4g} GPa). Feedforward, gain schedule, friction compensation and "
             "curvature design stay those of the model; a stiffness error of a few percent "
             "is what identifying a flat bar's bending stiffness leaves, and it is the "
             "parameter the elastic feedforward is most sensitive to.",
             f"{changed} of {len(a)} verdicts change.", "",
             "| trajectory | case | e_max exact plant | e_max under model error | ideal "
             "e_max exact | ideal e_max under model error |", "|---|---|---|---|---|---|"]
    for r, q in zip(exact["table1"], perturbed["table1"]):
        lines.append(f"| {r['trajectory']} | {r['case']} | {r['e_max'] * mm:.3f} | "
                     f"{q['e_max'] * mm:.3f} | {r['ideal_e_max'] * mm:.3f} | "
                     f"{q['ideal_e_max'] * mm:.3f} |")
    lines += ["", "| trajectory | load [kg] | curvature control | e_rms exact | e_rms under "
              "model error | e_max exact | e_max under model error |",
              "|---|---|---|---|---|---|---|"]
    for r, q in zip(exact["fig11"], perturbed["fig11"]):
        lines.append(f"| {r['trajectory']} | {r['load']:g} | {r['curvature']} | "
                     f"{r['e_rms'] * mm:.3f} | {q['e_rms'] * mm:.3f} | "
                     f"{r['e_max'] * mm:.2f} | {q['e_max'] * mm:.2f} |")
    lines += ["", "| claim | exact plant | under model error |", "|---|---|---|"]
    for x, y in zip(a, b):
        lines.append(f"| {x.text} | {verdict[x.ok]} ({x.numbers}) | {verdict[y.ok]} "
                     f"({y.numbers}) |")
    return ReportSection("Under model error", tuple(lines))


#: what every figure of the report shows, keyed as in :func:`write_figures`
FIGURE_CAPTIONS = {
    "fig3_line-0.5": "Fig. 3: E path on line-0.5, elastic (case 1) vs rigid (case 4) "
                     "feedforward; the deviation from the desired path is magnified by "
                     "the factor in the title.",
    "fig3_ellipse-2": "Fig. 3: the same on ellipse-2.",
    "fig4_errors": "Fig. 4: camera-measured e_rms and e_max of the Table 1 cases.",
    "fig5_replayed_movers": "Fig. 5: E error when the closed-loop mover motion is "
                            "replayed on the model (what the mover accuracy alone gives).",
    "fig6_mover_errors": "Fig. 6: mover tracking errors of cases 1-3.",
    "fig8_Q11_Q21": "Fig. 8: the curvature controller's input directions Q11, Q21 "
                    "over s1 + s2; Q21 changes sign next to the toggle.",
    "fig9_load_path": "Fig. 9: line-0.5 with the extra load unknown to feedforward and "
                      "controllers, without and with curvature control.",
    "fig10_load_curvature": "Fig. 10: curvature, E_y error and mover corrections of "
                            "the loaded line-0.5.",
    "fig11_curvature_control": "Fig. 11: e_rms and e_max without and with curvature "
                               "control.",
}


def write_figures(out: Path, params: ManipulatorParameters, runs: dict, table1, fig5,
                  fig6, fig11, loaded: dict, n_seeds: int,
                  animation: bool = True) -> dict[str, Path]:
    """All reproduction figures (PNG) and the animation of the loaded line (GIF).

    Parameters
    ----------
    out : path
        Folder of the figures.
    params : ManipulatorParameters
    runs : dict
        (case, trajectory) -> Run of the Table 1 cases.
    table1, fig5, fig6, fig11 : list of dict
        Rows of the figures' tables (as written to the CSVs).
    loaded : dict
        "off", "p", "lqr" -> Run of line-0.5 with the extra load
        (``params.extra_load.mass``).
    n_seeds : int
        Camera seeds behind the bars (says what the error bars are).
    animation : bool
        Also write the GIFs of the loaded line without and with LQR curvature control.

    Returns
    -------
    dict
        Key (file stem, as in :data:`FIGURE_CAPTIONS`) -> path.
    """
    bars = plotting.error_bar_caption(n_seeds)
    fig = {}
    for n in ("line-0.5", "ellipse-2"):
        fig[f"fig3_{n}"] = plotting.plot_paths(
            {"case 1: elastic feedforward": runs[1, n],
             "case 4: rigid feedforward": runs[4, n]},
            f"Fig. 3: {n}, elastic (case 1) vs rigid (case 4) feedforward",
            out / f"fig3_{n}.png")
    labels = {c: f"case {c}" for c in CASES}
    fig["fig4_errors"] = plotting.plot_bars(
        table1, "case", out / "fig4_errors.png",
        "Fig. 4: E tracking errors of the Table 1 cases (camera-measured)", bars, labels)
    fig["fig5_replayed_movers"] = plotting.plot_bars(
        fig5, "case", out / "fig5_replayed_movers.png",
        "Fig. 5: E errors with the closed-loop mover motion replayed on the model",
        "Ideal E, deterministic replay: one value per bar, no error bars.", labels)
    fig["fig6_mover_errors"] = plotting.plot_mover_bars(fig6, out / "fig6_mover_errors.png")
    fig["fig8_Q11_Q21"] = plotting.plot_schedule(design_mode(params), toggle_sum(params),
                                                 out / "fig8_Q11_Q21.png")
    load = params.extra_load.mass
    named = {plotting.CURVATURE_LABELS[k]: r for k, r in loaded.items()}
    fig["fig9_load_path"] = plotting.plot_paths(
        named, f"Fig. 9: line-0.5 + {load:g} kg load, without and with curvature control",
        out / "fig9_load_path.png")
    fig["fig10_load_curvature"] = plotting.plot_curvature_runs(
        loaded, out / "fig10_load_curvature.png",
        f"Fig. 10: line-0.5 with a {load:g} kg load unknown to the controllers,\n"
        "without vs with curvature control")
    fig["fig11_curvature_control"] = plotting.plot_curvature_bars(
        fig11, out / "fig11_curvature_control.png", bars)
    if animation:
        from ..visual.mechanism import animate_run

        # 20 frames/s over the motion and the first second after it: a few seconds
        # and about 200 kB
        traj = get_trajectory("line-0.5")
        for cc in ("off", "lqr"):
            fig[f"animation_load_{cc}"] = animate_run(
                loaded[cc], out / f"animation_load_{cc}.gif", fps=20,
                t_range=(traj.window[0] - 0.2, min(traj.window[1] + 1.0,
                                                   float(loaded[cc].t[-1]))))
    return fig


def _settling(row) -> str:
    t = f"{row['settling_time']:.2f} s"
    return t if row["settled"] else f"> {t} (still vibrating when the run ends)"


def _get(rows, **kw):
    for r in rows:
        if all(r[k] == v for k, v in kw.items()):
            return r
    raise KeyError(kw)


@dataclass(frozen=True)
class ReportSection:
    """An extra section of REPORT.md (e.g. model error, end-effector feedback).

    Attributes
    ----------
    title : str
        Heading (without the ``##``).
    lines : tuple of str
        Markdown lines of the body.
    figures : tuple of (path, caption)
        Images embedded after the body, paths relative to the report or absolute
        inside its folder.
    """

    title: str
    lines: tuple[str, ...] = ()
    figures: tuple[tuple[str | os.PathLike, str], ...] = ()

    def markdown(self, out: Path) -> list[str]:
        """The section as Markdown lines, images linked relative to ``out``.

        Parameters
        ----------
        out : path
            Folder of the report.
        """
        body = ["", f"## {self.title}", "", *self.lines]
        for path, caption in self.figures:
            body += figure_markdown(out, path, caption)
        return body


def figure_markdown(out: Path, path: str | os.PathLike, caption: str) -> list[str]:
    """An embedded image with its caption, as Markdown lines.

    Parameters
    ----------
    out : path
        Folder of the report (links are relative to it).
    path : path
        The image inside ``out``: absolute, relative to the working directory (as
        ``out / name`` is for a relative ``out``) or relative to ``out``.
    caption : str
        Alt text and the italic caption under the image.
    """
    folder, image = Path(out).absolute(), Path(path)
    if not image.is_absolute():
        here = image.absolute()
        image = here if here.is_relative_to(folder) else folder / image
    rel = Path(os.path.relpath(image, folder))
    return ["", f"![{caption}]({rel.as_posix()})", "", f"*{caption}*"]


@dataclass(frozen=True)
class Claim:
    """One claim of the paper checked against our numbers.

    Attributes
    ----------
    text : str
        The claim.
    ok : bool
        Whether our numbers agree.
    numbers : str
        The numbers behind the verdict.
    """

    text: str
    ok: bool
    numbers: str


def claims(table1, fig5, fig6, fig11, params: ManipulatorParameters) -> list[Claim]:
    """The claims of sections 3.2 and 4.2, each with its verdict and numbers.

    Parameters
    ----------
    table1, fig5, fig6, fig11 : list of dict
        Rows of the figures' tables.
    params : ManipulatorParameters
        The model (its extra load is the paper's section 4.2 load).
    """
    mm = 1e3
    load = params.extra_load.mass
    out: list[Claim] = []

    def claim(text, ok, numbers):
        out.append(Claim(text, bool(ok), numbers))

    for name in ("line-0.5", "ellipse-2"):
        c1, c4 = _get(table1, trajectory=name, case=1), _get(table1, trajectory=name, case=4)
        claim(f"elastic feedforward (case 1) beats rigid (case 4) on {name}",
              c1["e_rms"] < c4["e_rms"], f"e_rms {c1['e_rms'] * mm:.3f} vs "
              f"{c4['e_rms'] * mm:.3f}")
        c3 = _get(table1, trajectory=name, case=3)
        claim(f"even the badly tuned elastic case 3 beats the rigid case 4 on {name}",
              c3["e_rms"] < c4["e_rms"], f"e_rms {c3['e_rms'] * mm:.3f} vs "
              f"{c4['e_rms'] * mm:.3f}")
    l05, l2 = _get(table1, trajectory="line-0.5", case=1), _get(table1, trajectory="line-2",
                                                                 case=1)
    claim("the slow line-2 has smaller errors than line-0.5", l2["e_rms"] < l05["e_rms"],
          f"case 1 e_rms {l2['e_rms'] * mm:.3f} vs {l05['e_rms'] * mm:.3f}")
    c4, c3 = _get(table1, trajectory="line-2", case=4), _get(table1, trajectory="line-2",
                                                             case=3)
    claim("on the slow line-2 the rigid case 4 beats the elastic case 3 and is close to "
          "cases 1 and 2", c4["e_rms"] < c3["e_rms"],
          f"e_rms case 4 {c4['e_rms'] * mm:.3f}, case 3 {c3['e_rms'] * mm:.3f}, case 1 "
          f"{_get(table1, trajectory='line-2', case=1)['e_rms'] * mm:.3f}")
    for name in TRAJECTORY_NAMES:
        m1, m2 = _get(fig6, trajectory=name, case=1), _get(fig6, trajectory=name, case=2)
        claim(f"friction compensation and gain scheduling improve the movers (case 1 vs "
              f"2, {name})", m1["mover1_e_rms"] < m2["mover1_e_rms"] and
              m1["mover2_e_rms"] < m2["mover2_e_rms"],
              f"mover e_rms {m1['mover1_e_rms'] * 1e6:.1f}/{m1['mover2_e_rms'] * 1e6:.1f} "
              f"vs {m2['mover1_e_rms'] * 1e6:.1f}/{m2['mover2_e_rms'] * 1e6:.1f} um")
        r1, r2 = _get(fig5, trajectory=name, case=1), _get(fig5, trajectory=name, case=2)
        claim(f"replaying the closed-loop mover motion, case 1 outperforms case 2 ({name}, "
              "Fig. 5)", r1["e_rms"] < r2["e_rms"], f"e_rms {r1['e_rms'] * mm:.4f} vs "
              f"{r2['e_rms'] * mm:.4f}")
    off = _get(fig11, trajectory="line-0.5", load=load, curvature="off")
    for cc in ("p", "lqr"):
        r = _get(fig11, trajectory="line-0.5", load=load, curvature=cc)
        claim(f"with the {load:g} kg load, {cc.upper()} curvature control reduces e_max",
              r["e_max"] < off["e_max"], f"{r['e_max'] * mm:.2f} vs {off['e_max'] * mm:.2f}")
        claim(f"with the {load:g} kg load, {cc.upper()} curvature control reduces the overshoot "
              "at the end of the path", r["end_overshoot"] < off["end_overshoot"],
              f"largest error in the 0.5 s after the motion {r['end_overshoot'] * mm:.2f} "
              f"vs {off['end_overshoot'] * mm:.2f}")
        claim(f"with the {load:g} kg load, {cc.upper()} curvature control shortens the residual "
              "vibration", r["settled"] and r["settling_time"] < off["settling_time"],
              f"settling {_settling(r)} vs {_settling(off)}")
    for name in ("line-0.5", "ellipse-2"):
        off = _get(fig11, trajectory=name, load=0.0, curvature="off")
        for cc in ("p", "lqr"):
            r = _get(fig11, trajectory=name, load=0.0, curvature=cc)
            claim(f"without load, {cc.upper()} curvature control improves e_rms on {name} "
                  "(Fig. 11)", r["e_rms"] < off["e_rms"],
                  f"camera e_rms {r['e_rms'] * mm:.3f} vs {off['e_rms'] * mm:.3f}; ideal "
                  f"{r['ideal_e_rms'] * mm:.3f} vs {off['ideal_e_rms'] * mm:.3f}")
    return out


def write_report(out: Path, table1, fig5, fig6, fig11, seeds, params,
                 lqr_match=None, figures: dict[str, Path] | None = None,
                 extra_sections: Sequence[ReportSection] = ()) -> Path:
    """REPORT.md: each claim of sections 3.2 and 4.2 with our numbers, the figures
    embedded (relative links) next to their tables.

    Parameters
    ----------
    out : path
        Folder of the report and its figures.
    table1, fig5, fig6, fig11 : list of dict
        Rows of the figures' tables.
    seeds : sequence of int
        Camera seeds of the measured figures.
    params : ManipulatorParameters
    lqr_match : LqrMatch, optional
        The LQR tuning run, reported when given.
    figures : dict, optional
        Key -> path as returned by :func:`write_figures`; the keys of
        :data:`FIGURE_CAPTIONS` are embedded, ``animation_load_*`` linked.
    extra_sections : sequence of ReportSection
        Further sections, placed after the claims and before the differences.
    """
    mm = 1e3
    load = params.extra_load.mass
    figures = figures or {}

    def embed(*keys) -> list[str]:
        out_lines = []
        for k in keys:
            if k in figures:
                out_lines += figure_markdown(out, figures[k], FIGURE_CAPTIONS[k])
        return out_lines
    lines = [f"# Reproduction of the paper in simulation (lambda-exu {versions()['lambda-exu']})",
             "", f"Seeds per figure: {len(seeds)}. Errors are camera-measured (emulated "
             "video tracking) unless marked 'ideal'"
             + ("; +- is the standard deviation over the seeds" if len(seeds) > 1 else "")
             + ". All numbers in mm.", "",
             "## Table 1 cases (Fig. 4)", "",
             "| trajectory | case | e_rms | e_max | ideal e_rms | ideal e_max |",
             "|---|---|---|---|---|---|"]
    for r in table1:
        spread = f" +- {r['e_rms_std'] * mm:.3f}" if len(seeds) > 1 else ""  # one: none
        lines.append(f"| {r['trajectory']} | {r['case']} | {r['e_rms'] * mm:.3f}{spread} | "
                     f"{r['e_max'] * mm:.3f} | "
                     f"{r['ideal_e_rms'] * mm:.3f} | {r['ideal_e_max'] * mm:.3f} |")
    lines += embed("fig3_line-0.5", "fig3_ellipse-2", "fig4_errors",
                   "fig5_replayed_movers", "fig6_mover_errors")
    claim_lines = [f"- **{'agrees' if c.ok else 'does not agree'}**: {c.text} ({c.numbers})"
                   for c in claims(table1, fig5, fig6, fig11, params)]
    if lqr_match is not None:
        lines += ["", f"LQR input weight tuned on line-0.5 with the {load:g} kg load so that its "
                  f"largest mover correction ({lqr_match.correction_lqr * mm:.2f}) equals "
                  f"the P controller's ({lqr_match.correction_p * mm:.2f}): "
                  f"aggressiveness {lqr_match.aggressiveness:.3f}, R = {lqr_match.R:.4g}, "
                  f"{lqr_match.runs} runs; the ellipse uses aggressiveness "
                  f"{AGGRESSIVE_LQR:g}."]
    curvature_figs = embed("fig8_Q11_Q21", "fig9_load_path", "fig10_load_curvature",
                           "fig11_curvature_control")
    anims = [(k, figures[k]) for k in ("animation_load_off", "animation_load_lqr")
             if k in figures]
    if curvature_figs or anims:
        lines += ["", "## Curvature control with the unknown load (Figs. 8-11)"]
        lines += curvature_figs
        if anims:
            names = {"animation_load_off": "without curvature control",
                     "animation_load_lqr": "with the LQR curvature controller"}
            links = ", ".join(f"[{names[k]}]({Path(os.path.relpath(p, out)).as_posix()})"
                              for k, p in anims)
            lines += ["", f"Animations of the loaded line-0.5 (mechanism with the long "
                      f"link's bending magnified, E trace, |E - E_d|): {links}."]
    lines += ["", "## Claims of sections 3.2 and 4.2", ""] + claim_lines
    for section in extra_sections:
        lines += section.markdown(out)
    lines += [
        "", "## Where and why the simulation differs", "",
        "- Outside the section 'Under model error' the simulated plant is the model the "
        "feedforward was computed on, so the elastic cases are limited by the drives and "
        "the camera, not by model inaccuracies as in the paper's measurements (section "
        "3.2).",
        "- Curvature control damps the residual vibration by orders of magnitude, and "
        "its position corrections move E. The result hangs on the drift high-pass, "
        "which the paper leaves to its reference [6]. The P controller's correction is "
        "about Q Pcc times the integral of kappa_ff - kappa; under the load's "
        "quasi-static extra bending that integral returns to zero at the end of the "
        "motion, and the high-pass leaves about 0.9 w T of the peak correction there. "
        "With a 0.5 Hz corner both movers end about 6 mm off, the direction that moves "
        "E most near the end pose (dE_y/ds about -2.4 per mover), and both controllers "
        "raise e_max; with the default 0.2 Hz both lower it, and a left-over correction "
        "takes about 1 s (P) and 3 s (LQR) to leak away (README, "
        "examples/curvature_high_pass.py).",
        "- Without the load the simulated feedforward has no model error, so the "
        "curvature already follows kappa_ff up to the drives' small errors and the "
        "gauge noise. The controllers have little to correct, and what they correct "
        "moves E: the ideal e_rms rises by about a tenth of a millimetre (more with the "
        "ellipse's aggressive LQR), while the camera, which quantises to 0.33 mm, "
        "moves by similar amounts either way. The paper's rig has model errors for "
        "them to correct (Fig. 11).",
        "- Camera quantisation (0.33 mm/pixel, whole-pixel centroids) dominates the "
        "measured errors of the well-tuned elastic cases.", ""]
    return write_text_atomic(out / "REPORT.md", "\n".join(lines))

"""Beyond the paper: end-effector feedback from the online estimate against curvature
control, with the unknown load, over loads, trajectories and a stiffer plant.

:func:`beyond_the_paper` runs case 1 (elastic feedforward, well-tuned cascade) with

- no extra control ("off"), P and LQR curvature control ("P", "LQR"),
- EE feedback on the estimated E ("EE", :mod:`lambda_exu.controllers.ee_feedback`),

scores each with the camera (mean of the seeds) and writes a figure of the E error over
time (ideal measurement, first seed) and a CSV table; the rows are returned for a
report section. On the stiffer plant the loop runs with the default sensors and with
the optional accelerometer at E as well, and the section says whether the camera
resolves the difference each makes, from the seed-by-seed differences: with the
default sensors the camera's synchronisation by the paper's 2 mm rule scatters its
e_max by more than the 0.09 mm the loop gains there in ideal E (-0.02 +- 0.21 mm over
30 seeds, 95 % confidence); with the accelerometer the loop gains 0.3-0.4 mm in ideal
E and the camera resolves it (-0.15 +- 0.11 mm over 30 seeds).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..controllers.closed_loop import ControlError, Run, run_closed_loop
from ..inversion.cache import cached_feedforward
from ..inversion.trajectories import get_trajectory
from ..models.parameters import ManipulatorParameters
from ..storage import write_csv_atomic
from ._pool import Done, Pool
from .paper import ReportSection

__all__ = ["CONFIDENCE", "CONTROLLERS", "SETTLE_BAND", "STIFFER_CONTROLLERS",
           "beyond_the_paper", "beyond_section", "paired_difference", "settling_time",
           "stiffer_plant", "stiffer_sentence"]

#: the compared controllers: label -> settings of ``run_closed_loop``
CONTROLLERS = {"off": {}, "P": {"curvature": "p"}, "LQR": {"curvature": "lqr"},
               "EE": {"feedback": "ee"}}
#: the stiffer plant's rows: no feedback, and EE feedback without and with the optional
#: accelerometer at E (which sees the stiffer link's E that the model's gauge reading
#: misjudges: the loop gains 0.3-0.4 mm in ideal E with it, 0.09 without)
STIFFER_CONTROLLERS = {"off": CONTROLLERS["off"], "EE": CONTROLLERS["EE"],
                       "EE + accelerometer": {"feedback": "ee", "accelerometer": True}}
_SETTINGS = {**CONTROLLERS, **STIFFER_CONTROLLERS}
#: E is back at the end point once |E - E_d| stays below this [m] (issue 14)
SETTLE_BAND = 1e-3
#: two-sided confidence level at which a mean paired difference counts as resolved
CONFIDENCE = 0.95


def settling_time(run: Run, band: float = SETTLE_BAND) -> float:
    """Time after the motion from which |E - E_d| (ideal) stays within ``band`` [s];
    inf when it is still outside at the end of the run.

    Parameters
    ----------
    run : Run
        A closed-loop run.
    band : float
        Error band [m].
    """
    t1 = get_trajectory(run.meta["trajectory"]).window[1]
    e = np.linalg.norm(run.result.E - run.E_desired, axis=1)
    out = (run.t > t1) & (e > band)
    if not out.any():
        return 0.0
    k = np.flatnonzero(out)[-1]
    return float("inf") if k == run.t.size - 1 else float(run.t[k] - t1)


def stiffer_plant(params: ManipulatorParameters, factor: float = 1.05
                  ) -> ManipulatorParameters:
    """The plant with the long link's Young's modulus scaled by ``factor``.

    Parameters
    ----------
    params : ManipulatorParameters
        The model.
    factor : float
        Scale of Young's modulus [-].
    """
    ll = params.long_link
    return replace(params, long_link=replace(ll, youngs_modulus=factor * ll.youngs_modulus))


def _job(params, plant, trajectory: str, load: float, label: str, seed: int,
         trace: bool) -> dict:
    try:
        run = run_closed_loop(case=1, trajectory=trajectory, load=load, params=params,
                              plant=plant, measure="camera", seed=seed,
                              feedforward=cached_feedforward(params, trajectory, "elastic"),
                              **_SETTINGS[label])
    except ControlError as err:
        return {"error": str(err)}
    return _summary(run, trace)


def _summary(run: Run, trace: bool) -> dict:
    """What a row takes from a run (and the figure's trace, with ``trace``)."""
    out = {"metrics": run.metrics, "settling": settling_time(run)}
    if trace:
        out["trace"] = (run.t, np.linalg.norm(run.result.E - run.E_desired, axis=1))
    return out


def paired_difference(a: list[float], b: list[float]) -> tuple[float, float]:
    """Mean and standard error of the seed-by-seed difference ``b - a``.

    The two runs of a seed share its camera clock and noise, so the difference of
    their camera scores is a paired sample.

    Parameters
    ----------
    a, b : list of float
        One value per seed, in the same seed order.

    Returns
    -------
    (float, float)
        Mean and standard error (nan for one seed) of ``b - a``.
    """
    d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    se = float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else float("nan")
    return float(d.mean()), se


def _stiffer_comparison(off: list[dict], ee: list[dict]) -> dict | None:
    """EE minus no feedback on the stiffer plant, camera and ideal e_max [m]."""
    if any("error" in r for r in off + ee):
        return None
    out: dict = {"seeds": len(off)}
    for key in ("e_max", "ideal_e_max"):
        out[key] = paired_difference([getattr(r["metrics"], key) for r in off],
                                     [getattr(r["metrics"], key) for r in ee])
    return out


def _row(trajectory: str, load: float, label: str, results: list[dict], plant: str
         ) -> dict:
    row = {"trajectory": trajectory, "load": load, "controller": label, "plant": plant,
           "seeds": len(results)}
    failed = [r["error"] for r in results if "error" in r]
    if failed:
        return dict(row, error=failed[0])
    m = [r["metrics"] for r in results]
    for key in ("e_max", "end_overshoot", "e_rms", "ideal_e_max", "ideal_e_rms"):
        row[key] = float(np.mean([getattr(x, key) for x in m]))
    row["settling_1mm"] = float(np.mean([r["settling"] for r in results]))
    est = [x.estimate_e_rms for x in m]
    row["estimate_e_rms"] = None if est[0] is None else float(np.mean(est))
    nees = [x.estimate_nees for x in m]
    row["estimate_nees"] = None if nees[0] is None else float(np.mean(nees))
    return row


def beyond_the_paper(out_dir: str | Path, params: ManipulatorParameters | None = None, *,
                     loads: tuple[float, ...] = (0.0, 0.1, 0.2, 0.4, 0.6),
                     other_trajectories: tuple[str, ...] = ("line-2", "ellipse-2"),
                     other_loads: tuple[float, ...] = (0.0, 0.4),
                     seeds: tuple[int, ...] = (0, 1, 2), figure_load: float = 0.4,
                     stiffness_factor: float = 1.05, workers: int = 1,
                     pool: Pool | None = None, runs: dict | None = None) -> dict:
    """Run the comparison, write ``beyond.csv`` and ``beyond_error.png``.

    Parameters
    ----------
    out_dir : path
        Folder of the table and the figure.
    params : ManipulatorParameters, optional
        Model (and plant, except in the stiffer-plant rows).
    loads : tuple of float
        Unknown loads on line-0.5 [kg].
    other_trajectories : tuple of str
        Further trajectories.
    other_loads : tuple of float
        Their loads [kg].
    seeds : tuple of int
        Camera and gauge noise seeds; metrics are their means.
    figure_load : float
        Load of the figure (line-0.5, first seed, ideal E error) [kg].
    stiffness_factor : float
        Plant with the long link this much stiffer, feedforward and EE design on the
        nominal model (rows with plant "E x factor"), no load.
    workers : int
        Processes the runs are spread over (ignored with ``pool``).
    pool : Pool, optional
        Worker pool to use (the reproduction's).
    runs : dict, optional
        Runs made already, keyed ``(trajectory, load, label, seed)``: case 1 with
        ``CONTROLLERS[label]`` on the model's plant, camera measurement, the elastic
        feedforward of ``params``; they are used instead of running them again (the
        reproduction passes its curvature-control runs).

    Returns
    -------
    dict
        ``rows``: one per trajectory, load, controller (and plant): camera e_max,
        end_overshoot, e_rms [m] (means over the seeds), ideal e_max / e_rms [m],
        settling_1mm [s], estimate_e_rms [m] and estimate_nees (EE only); a
        configuration whose run fails (ControlError) has the error instead of
        numbers. ``figure``: the PNG's path. ``stiffer``: EE minus no feedback on the
        stiffer plant, seed by seed, as (mean, standard error) [m] of the camera
        ``e_max`` and of ``ideal_e_max``, and ``seeds``; None if a run failed.
        ``stiffer_accelerometer``: the same for EE feedback with the accelerometer.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = ManipulatorParameters() if params is None else params
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stiff = stiffer_plant(params, stiffness_factor)
    plant_name = f"E x {stiffness_factor:g}"
    configs = [("line-0.5", load, label, params, "nominal") for load in loads
               for label in CONTROLLERS]
    configs += [(tr, load, label, params, "nominal") for tr in other_trajectories
                for load in other_loads for label in CONTROLLERS]
    configs += [("line-0.5", 0.0, label, stiff, plant_name) for label in STIFFER_CONTROLLERS]
    for tr in {c[0] for c in configs}:
        # here first: workers forked later inherit it, a given pool's workers (forked
        # already) read it from the disk cache instead of inverting once each
        cached_feedforward(params, tr, "elastic")
    runs = {} if runs is None else runs
    own = pool is None
    pool = Pool(workers) if own else pool

    def result(tr, load, label, plant, seed):
        trace = tr == "line-0.5" and load == figure_load and plant is params \
            and seed == seeds[0]
        made = runs.get((tr, load, label, seed)) if plant is params else None
        if made is not None:
            return Done(_summary(made, trace))
        return pool.submit([(_job, (params, plant, tr, load, label, seed, trace))])[0]

    try:
        futures = [[result(tr, load, label, plant, seed) for seed in seeds]
                   for tr, load, label, plant, _ in configs]
        results = [[f.result() for f in fs] for fs in futures]
    finally:
        if own:
            pool.close()
    rows, traces = [], {}
    for (tr, load, label, _, plant_name_), res in zip(configs, results):
        rows.append(_row(tr, load, label, res, plant_name_))
        if "trace" in res[0]:
            traces[label] = res[0]["trace"]
    off, ee, ee_acc = results[-3:]
    stiffer = _stiffer_comparison(off, ee)
    stiffer_acc = _stiffer_comparison(off, ee_acc)
    write_csv_atomic(out / "beyond.csv", rows)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    names = {"off": "no curvature control", "P": "curvature P", "LQR": "curvature LQR",
             "EE": "end-effector feedback (EKF + LQR)"}
    for label, (t, e) in traces.items():
        ax.semilogy(t, 1e3 * np.maximum(e, 1e-6), label=names[label])
    t0, t1 = get_trajectory("line-0.5").window
    ax.axvspan(t0, t1, color="0.9", label="motion")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|E - E_d| [mm] (ideal, log)")
    ax.set_title(f"Beyond the paper: line-0.5, case 1, unknown {figure_load:g} kg load\n"
                 "curvature control vs end-effector feedback on the estimated E")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    figure = out / "beyond_error.png"
    fig.savefig(figure, dpi=110)
    plt.close(fig)
    return {"rows": rows, "figure": figure, "stiffer": stiffer,
            "stiffer_accelerometer": stiffer_acc, "stiffness_factor": stiffness_factor}


def stiffer_sentence(stiffer: dict | None, factor: float, loop: str = "EE feedback"
                     ) -> str:
    """The report's reading of the stiffer-plant rows: whether the camera resolves the
    difference EE feedback makes, beside the same difference in ideal E.

    Resolved means that the :data:`CONFIDENCE` interval of the mean seed-by-seed
    difference (Student's t, paired over the seeds) excludes zero.

    Parameters
    ----------
    stiffer, factor : dict or None, float
        ``stiffer`` (or ``stiffer_accelerometer``) and ``stiffness_factor`` of
        :func:`beyond_the_paper`.
    loop : str
        Name of the compared loop in the sentence.
    """
    from scipy.stats import t as student

    if stiffer is None:
        return f"Stiffer plant, {loop}: a run failed, no comparison."
    mm, n = 1e3, stiffer["seeds"]
    q = float(student.ppf(0.5 + CONFIDENCE / 2, n - 1)) if n > 1 else float("nan")
    (cam, se), (ideal, ideal_se) = stiffer["e_max"], stiffer["ideal_e_max"]
    if not np.isfinite(q * se):
        return (f"Plant E x {factor:g}, {loop} minus no feedback: camera e_max "
                f"{cam * mm:+.3f} mm, ideal e_max {ideal * mm:+.3f} mm (one seed, no "
                "confidence interval).")
    if abs(cam) > q * se:
        verdict = "the camera resolves it: " + ("lower" if cam < 0 else "higher") + \
            f" with {loop}"
    else:
        verdict = (f"the interval contains zero, so the camera does not resolve it "
                   f"with {n} seeds: its e_max scatters from seed to seed by more than "
                   "the difference")
    level = f"{CONFIDENCE * 100:g} %"
    return (f"Plant E x {factor:g}, {loop} minus no feedback, seed by seed: camera "
            f"e_max {cam * mm:+.3f} +- {q * se * mm:.2g} mm ({level} confidence over {n} "
            f"seeds; {verdict}); ideal e_max {ideal * mm:+.3f} +- {q * ideal_se * mm:.2g}"
            " mm.")


def beyond_section(result: dict) -> ReportSection:
    """The report's section "Beyond the paper" from :func:`beyond_the_paper`.

    Parameters
    ----------
    result : dict
        What :func:`beyond_the_paper` returned.
    """
    mm = 1e3
    lines = ["End-effector feedback (`feedback = \"ee\"`): an extended Kalman filter on the "
             "reduced flexible model in independent coordinates estimates E from the "
             "quantised encoders, the emulated strain-gauge bridge (offset and drift as "
             "states) and the current commands, with the unknown load mass as a state; "
             "an LQR with integral action on E, scheduled over s1 + s2 and the estimated "
             "load, corrects the mover references instead of curvature control. Camera "
             "e_max / end overshoot [mm] (mean over the seeds), E back within 1 mm of the "
             "end point after the motion [s] and ideal e_max [mm] (ideal E):", "",
             "| trajectory | load [kg] | plant | controller | e_max | end overshoot | "
             "back within 1 mm | ideal e_max | estimate rms error |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        if "error" in r:
            lines.append(f"| {r['trajectory']} | {r['load']:g} | {r['plant']} | "
                         f"{r['controller']} | failed: {r['error']} | | | | |")
            continue
        est = "" if r["estimate_e_rms"] is None else f"{r['estimate_e_rms'] * mm:.3f}"
        back = ("not by the run's end" if not np.isfinite(r["settling_1mm"])
                else f"{r['settling_1mm']:.2f}")
        lines.append(f"| {r['trajectory']} | {r['load']:g} | {r['plant']} | "
                     f"{r['controller']} | {r['e_max'] * mm:.2f} | "
                     f"{r['end_overshoot'] * mm:.2f} | {back} | "
                     f"{r['ideal_e_max'] * mm:.3f} | {est} |")
    factor = result["stiffness_factor"]
    lines += ["", stiffer_sentence(result["stiffer"], factor)]
    if "stiffer_accelerometer" in result:  # a result of 0.8.1 or before has none
        lines += ["", stiffer_sentence(result["stiffer_accelerometer"], factor,
                                       "EE feedback with the accelerometer at E")]
    return ReportSection("Beyond the paper: end-effector feedback", tuple(lines),
                         ((result["figure"], "E error over time on the loaded line-0.5: "
                           "no curvature control, curvature P and LQR, end-effector "
                           "feedback"),))

"""Beyond the paper: end-effector feedback from the online estimate against curvature
control, with the unknown load, over loads, trajectories and a stiffer plant.

:func:`beyond_the_paper` runs case 1 (elastic feedforward, well-tuned cascade) with

- no extra control ("off"), P and LQR curvature control ("P", "LQR"),
- EE feedback on the estimated E ("EE", :mod:`lambda_exu.controllers.ee_feedback`),

scores each with the camera (mean of the seeds) and writes a figure of the E error over
time (ideal measurement, first seed) and a CSV table; the rows are returned for a
report section.
"""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..controllers.closed_loop import ControlError, Run, cached_feedforward, simulate
from ..inversion.trajectories import get_trajectory
from ..models.parameters import ManipulatorParameters

__all__ = ["CONTROLLERS", "SETTLE_BAND", "beyond_the_paper", "settling_time",
           "stiffer_plant"]

#: the compared controllers: label -> keyword arguments of ``simulate``
CONTROLLERS = {"off": {}, "P": {"curvature": "p"}, "LQR": {"curvature": "lqr"},
               "EE": {"feedback": "ee"}}
#: E is back at the end point once |E - E_d| stays below this [m] (issue 14)
SETTLE_BAND = 1e-3


def settling_time(run: Run, band: float = SETTLE_BAND) -> float:
    """Time after the motion from which |E - E_d| (ideal) stays within ``band`` [s];
    inf when it is still outside at the end of the run."""
    t1 = get_trajectory(run.meta["trajectory"]).window[1]
    e = np.linalg.norm(run.result.E - run.E_desired, axis=1)
    out = (run.t > t1) & (e > band)
    if not out.any():
        return 0.0
    k = np.flatnonzero(out)[-1]
    return float("inf") if k == run.t.size - 1 else float(run.t[k] - t1)


def stiffer_plant(params: ManipulatorParameters, factor: float = 1.05
                  ) -> ManipulatorParameters:
    """The plant with the long link's Young's modulus scaled by ``factor``."""
    ll = params.long_link
    return replace(params, long_link=replace(ll, youngs_modulus=factor * ll.youngs_modulus))


def _row(trajectory: str, load: float, label: str, runs: list[Run], plant: str) -> dict:
    m = [r.metrics for r in runs]
    row = {"trajectory": trajectory, "load": load, "controller": label, "plant": plant,
           "seeds": len(runs)}
    for key in ("e_max", "end_overshoot", "e_rms", "ideal_e_max", "ideal_e_rms"):
        row[key] = float(np.mean([x[key] for x in m]))
    row["settling_1mm"] = float(np.mean([settling_time(r) for r in runs]))
    row["estimate_e_rms"] = (float(np.mean([x["estimate_e_rms"] for x in m]))
                             if "estimate_e_rms" in m[0] else None)
    row["estimate_nees"] = (float(np.mean([x["estimate_nees"] for x in m]))
                            if "estimate_nees" in m[0] else None)
    return row


def beyond_the_paper(out_dir: str | Path, params: ManipulatorParameters | None = None, *,
                     loads: tuple[float, ...] = (0.0, 0.1, 0.2, 0.4, 0.6),
                     other_trajectories: tuple[str, ...] = ("line-2", "ellipse-2"),
                     other_loads: tuple[float, ...] = (0.0, 0.4),
                     seeds: tuple[int, ...] = (0, 1, 2), figure_load: float = 0.4,
                     stiffness_factor: float = 1.05) -> list[dict]:
    """Run the comparison, write ``beyond.csv`` and ``beyond_error.png``.

    Parameters
    ----------
    out_dir : path
    params : ManipulatorParameters, optional
        Model (and plant, except in the stiffer-plant rows).
    loads : tuple of float
        Unknown loads on line-0.5 [kg].
    other_trajectories, other_loads
        Further trajectories and their loads [kg].
    seeds : tuple of int
        Camera and gauge noise seeds; metrics are their means.
    figure_load : float
        Load of the figure (line-0.5, first seed, ideal E error) [kg].
    stiffness_factor : float
        Plant with the long link this much stiffer, feedforward and EE design on the
        nominal model (rows with plant "stiff"), no load.

    Returns
    -------
    list of dict
        One row per trajectory, load, controller (and plant): camera e_max,
        end_overshoot, e_rms [m] (means over the seeds), ideal e_max / e_rms [m],
        settling_1mm [s], estimate_e_rms [m] and estimate_nees (EE only). A run that
        fails (ControlError) gives a row with the error instead of numbers.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = ManipulatorParameters() if params is None else params
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    h = params.drive.sample_time
    cases = [("line-0.5", load) for load in loads] + \
        [(tr, load) for tr in other_trajectories for load in other_loads]
    rows, traces = [], {}
    for trajectory, load in cases:
        ff = cached_feedforward(params, trajectory, "elastic", h)
        for label, kw in CONTROLLERS.items():
            try:
                runs = [simulate(1, trajectory, load=load, params=params, feedforward=ff,
                                 measure="camera", seed=seed, **kw) for seed in seeds]
            except ControlError as err:
                rows.append({"trajectory": trajectory, "load": load, "controller": label,
                             "plant": "nominal", "error": str(err)})
                continue
            rows.append(_row(trajectory, load, label, runs, "nominal"))
            if trajectory == "line-0.5" and load == figure_load:
                r = runs[0]
                traces[label] = (r.t, np.linalg.norm(r.result.E - r.E_desired, axis=1))
    stiff = stiffer_plant(params, stiffness_factor)
    ff = cached_feedforward(params, "line-0.5", "elastic", h)
    plant = f"E x {stiffness_factor:g}"
    for label in ("off", "EE"):
        try:
            runs = [simulate(1, "line-0.5", params=stiff, feedforward=ff, measure="camera",
                             seed=seed, design_params=params, **CONTROLLERS[label])
                    for seed in seeds]
        except ControlError as err:
            rows.append({"trajectory": "line-0.5", "load": 0.0, "controller": label,
                         "plant": plant, "error": str(err)})
            continue
        rows.append(_row("line-0.5", 0.0, label, runs, plant))
    keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k)
                  if k in rows[0] else 99)
    with open(out / "beyond.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    if traces:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for label, (t, e) in traces.items():
            ax.plot(t, 1e3 * e, label=label)
        t0, t1 = get_trajectory("line-0.5").window
        ax.axvspan(t0, t1, color="0.9")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("|E - E_d| [mm]")
        ax.set_title(f"line-0.5, case 1, unknown load {figure_load:g} kg (ideal E)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "beyond_error.png", dpi=120)
        plt.close(fig)
    return rows

"""Figures (matplotlib, Agg backend: no display needed).

Every figure states what it compares in its title, has units on its axes and legends
that say what each line is; captions that a figure needs (error bars, why a line is
flat) are printed under the axes. A function given ``path=None`` returns the open
figure instead of writing a PNG (for tests and notebooks).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_frequencies_over_stroke", "plot_motion_response", "plot_feedforward",
           "plot_run", "plot_estimate", "plot_schedule", "plot_paths", "plot_bars",
           "plot_mover_bars",
           "plot_curvature_runs", "plot_curvature_bars", "plot_headline",
           "deviation_magnification", "magnified_path", "log_axis", "CURVATURE_LABELS",
           "error_bar_caption", "run_title"]

#: legend names of the curvature-control settings
CURVATURE_LABELS = {"off": "curvature control off", "p": "curvature P",
                    "lqr": "curvature LQR"}
#: smallest |E - E_d| on log axes [mm]: below 1 um is round-off at rest, not tracking
_LOG_FLOOR_MM = 1e-3


def _save(fig, path: str | Path | None, tight: bool = True):
    if tight:
        fig.tight_layout()
    if path is None:
        return fig
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


class _PlainLogLocator(matplotlib.ticker.LogLocator):
    """Ticks at 1, 2 and 5 of each decade, or on a narrow range the coarsest of every
    integer multiple, every 0.5 and every 0.1 that puts three ticks in view (1, 2 and 5
    left one or none: 0.062-0.108 showed only 0.1, 0.98-1.32 only 1)."""

    _STEPS = ((1.0, 2.0, 5.0), tuple(range(1, 10)), tuple(np.arange(1.0, 10.0, 0.5)),
              tuple(np.arange(1.0, 10.0, 0.1)))

    def tick_values(self, vmin, vmax):
        lo, hi = sorted((vmin, vmax))
        if lo > 0 and np.isfinite(hi):
            decades = 10.0 ** np.arange(np.floor(np.log10(lo)), np.ceil(np.log10(hi)) + 1)
            for subs in self._STEPS:
                ticks = np.outer(decades, subs).ravel()
                if ((ticks >= lo) & (ticks <= hi)).sum() >= 3:
                    break
            self.set_params(subs=subs)
        return super().tick_values(vmin, vmax)


def log_axis(ax) -> None:
    """A log y axis labelled at 1, 2 and 5 of each decade in plain numbers (0.5, 2, 10),
    not matplotlib's 2x10^0 on the minor ticks of a range within a decade or two; a
    narrow range at the coarsest finer step that shows three ticks (0.06, 0.07, ...).

    Parameters
    ----------
    ax : matplotlib Axes
    """
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(_PlainLogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())


def _caption(fig, text: str, bottom: float) -> None:
    """Caption under the axes (``bottom``: figure fraction kept free for it)."""
    fig.tight_layout(rect=(0, bottom, 1, 1))
    fig.text(0.01, 0.01, text, fontsize=8, va="bottom", ha="left", wrap=True)


def error_bar_caption(n_seeds: int) -> str:
    """What the error bars of the camera-measured figures are.

    Parameters
    ----------
    n_seeds : int
        Camera-noise seeds behind each bar.
    """
    if n_seeds < 2:
        return ("One camera seed (--quick): no error bars; the full run shows the "
                "spread over three seeds.")
    return (f"Bars: mean over {n_seeds} camera-noise seeds; error bars: standard "
            "deviation over the seeds (numpy std, ddof = 0).")


def plot_frequencies_over_stroke(sums: np.ndarray, freqs: np.ndarray, toggle: float,
                                 path: str | Path | None,
                                 free: np.ndarray | None = None) -> Path:
    """f1..fn over s1 + s2 with the movers locked and (optionally) free.

    Parameters
    ----------
    sums : ndarray, shape (n,)
        s1 + s2 [m].
    freqs, free : ndarray, shape (n, k)
        Locked-mover and free-mover elastic frequencies [Hz] (``free`` optional).
    toggle : float
        s1 + s2 at the toggle [m].
    path : path or None
        PNG to write; None returns the open figure.
    """
    fig, ax = plt.subplots(figsize=(7.5, 5.6))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k in range(freqs.shape[1]):
        ax.plot(sums, freqs[:, k], color=colours[k], label=f"f{k + 1}, movers locked")
        if free is not None:
            ax.plot(sums, free[:, k], "--", color=colours[k],
                    label=f"f{k + 1}, movers free")
    ax.axvline(toggle, color="grey", ls=":", lw=1, label=f"toggle ({toggle:.3f} m)")
    ax.set_xlabel("s1 + s2 [m]")
    ax.set_ylabel("frequency [Hz]")
    log_axis(ax)
    ax.set_title("Eigenfrequencies over s1 + s2: movers locked vs free")
    # under the axes: the curves span the whole width
    ax.legend(fontsize=8, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.13))
    ax.grid(True, which="both", alpha=0.3)
    _caption(fig, "Locked lines are flat: with both movers locked, P1-J-P2 is a rigid "
             "triangle (two axially stiff links), so J is held and the long link is "
             "pinned at P1 and J whatever the pose. Free movers take part in the "
             "motion, and their frequencies vary with the pose (the two 0 Hz "
             "rigid-body modes of free movers are not drawn).", 0.1)
    return _save(fig, path, tight=False)


def plot_motion_response(result, path: str | Path | None,
                         E_desired: np.ndarray | None = None) -> Path:
    """E path, gauge curvature and modal coordinates of a simulation.

    Parameters
    ----------
    result : SimulationResult
    path : path or None
        PNG to write; None returns the open figure.
    E_desired : ndarray, shape (n, 2), optional
        Desired E [m], drawn dashed.
    """
    fig, axs = plt.subplots(1, 3, figsize=(13, 3.8))
    axs[0].plot(result.E[:, 0], result.E[:, 1], label="E (simulated)")
    if E_desired is not None:
        axs[0].plot(E_desired[:, 0], E_desired[:, 1], "--", label="E (desired)")
    axs[0].set_xlabel("x [m]")
    axs[0].set_ylabel("y [m]")
    axs[0].axis("equal")
    axs[0].legend()
    axs[0].set_title("end-effector path")
    axs[1].plot(result.t, result.kappa)
    axs[1].set_xlabel("t [s]")
    axs[1].set_ylabel("gauge curvature [1/m]")
    axs[1].set_title("strain-gauge curvature")
    for k in range(result.q_modal.shape[1]):
        axs[2].plot(result.t, result.q_modal[:, k], label=f"q{k + 1}")
    axs[2].set_xlabel("t [s]")
    axs[2].set_ylabel("elastic coordinate [-]")
    axs[2].set_title("elastic coordinates of the reduced link")
    if result.q_modal.shape[1]:
        axs[2].legend(fontsize=7, ncol=2)
    for ax in axs:
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_feedforward(ff, path: str | Path | None) -> Path:
    """Mover positions, velocities, forces and currents of a feedforward.

    Parameters
    ----------
    ff : Feedforward
    path : path or None
        PNG to write; None returns the open figure.
    """
    fig, axs = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for ax, key, label in ((axs[0, 0], "s", "s [m]"), (axs[0, 1], "v", "v [m/s]"),
                           (axs[1, 0], "F", "F [N]"), (axs[1, 1], "i", "i [A]")):
        y = getattr(ff, key)
        ax.plot(ff.t, y[:, 0], label="mover 1")
        ax.plot(ff.t, y[:, 1], label="mover 2")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axs[0, 0].legend()
    fig.suptitle(f"{ff.model} feedforward of {ff.trajectory}: mover positions, "
                 "velocities, forces and currents")
    for ax in axs[1]:
        ax.set_xlabel("t [s]")
    return _save(fig, path)


def deviation_magnification(E_desired: np.ndarray, deviations: list[np.ndarray],
                            share: float = 0.3) -> float:
    """Factor (1, 2, 5 x 10^k, at least 1, nearest on a log scale) that draws the
    largest deviation from the desired path about ``share`` of the path's extent.

    Parameters
    ----------
    E_desired : ndarray, shape (n, 2)
        Desired path [m].
    deviations : list of ndarray, shape (n, 2)
        E - E_d of each run [m].
    share : float
        Drawn size of the largest deviation relative to the path's extent [-].
    """
    extent = float(np.ptp(E_desired, axis=0).max())
    dev = max(float(np.linalg.norm(d, axis=1).max()) for d in deviations)
    if not (dev > 0 and extent > 0):
        return 1.0
    raw = share * extent / dev
    if raw <= 1.0:
        return 1.0
    k = np.floor(np.log10(raw))
    cands = np.array([1.0, 2.0, 5.0, 10.0]) * 10**k
    return float(cands[np.argmin(np.abs(np.log(cands / raw)))])


def magnified_path(E: np.ndarray, E_desired: np.ndarray, factor: float) -> np.ndarray:
    """E_d + factor (E - E_d): the path with its deviation magnified [m].

    Parameters
    ----------
    E, E_desired : ndarray, shape (n, 2)
        Actual and desired E [m].
    factor : float
        Magnification of the deviation [-].
    """
    return E_desired + factor * (E - E_desired)


def _path_panel(ax, runs: dict, magnification: float | str = "auto") -> float:
    first = next(iter(runs.values()))
    Ed = first.E_desired
    if magnification == "auto":
        magnification = deviation_magnification(
            Ed, [r.result.E - r.E_desired for r in runs.values()])
    m = float(magnification)
    for label, run in runs.items():
        P = magnified_path(run.result.E, run.E_desired, m)
        # wider than the desired path drawn over it: a run on the path at this scale
        # (case 1 beside case 4) shows as a band around the dashes, not under them
        ax.plot(P[:, 0], P[:, 1], lw=2.4, label=label)
    # the desired path last and thin: it stays visible on top of a close run
    ax.plot(Ed[:, 0], Ed[:, 1], "k--", lw=1, label="desired path")
    ax.plot(*Ed[0], "ko", ms=4)
    ax.annotate("start", Ed[0], textcoords="offset points", xytext=(6, -4), fontsize=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(5))
    ax.grid(True, alpha=0.3)
    return m


def plot_paths(runs: dict, title: str, path: str | Path | None,
               magnification: float | str = "auto") -> Path:
    """Desired and simulated E paths of several runs, deviation magnified (Figs. 3
    and 9).

    Parameters
    ----------
    runs : dict of label -> Run
        Runs of one trajectory; the first one's desired path is drawn.
    title : str
    path : path or None
        PNG to write; None returns the open figure.
    magnification : float or "auto"
        Factor on the deviation from the desired path (shown in the title).
    """
    fig, ax = plt.subplots(figsize=(6.2, 6.0))
    m = _path_panel(ax, runs, magnification)
    ax.set_title(f"{title}\n(deviation from the desired path magnified x{m:g})",
                 fontsize=10)
    # under the axes: any corner of the plot may hold a path
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    return _save(fig, path)


def run_title(meta: dict) -> str:
    """What a run's plots are of: case, trajectory and, where set, the load, the
    controllers beyond the cascade, the measurement and a plant apart from the model.

    Parameters
    ----------
    meta : dict
        ``Run.meta``.
    """
    st = meta.get("settings", {})
    parts = [f"case {meta.get('case')}", str(meta.get("trajectory"))]
    if st.get("load"):
        parts.append(f"load {st['load']:g} kg")
    if st.get("curvature", "off") != "off":
        parts.append(f"curvature {st['curvature']}")
    if st.get("feedback", "off") != "off":
        parts.append(f"feedback {st['feedback']}")
    if st.get("measure", "ideal") != "ideal":
        parts.append(f"{st['measure']} seed {st.get('seed', 0)}")
    if meta.get("plant_difference"):
        parts.append("plant != model")
    return ", ".join(parts)


#: the PNGs of :func:`plot_run`
RUN_PLOTS = ("path.png", "error.png", "mover_error.png")
#: the figure a run with the end-effector estimator adds (:func:`plot_run`)
ESTIMATE_PLOT = "estimate.png"


def plot_run(run, out_dir: str | Path | None = None) -> list:
    """E path vs desired, E error over time and mover errors of a closed-loop run, and
    with the end-effector estimator its error, covariance and NEES.

    Parameters
    ----------
    run : Run
    out_dir : path, optional
        Folder for ``path.png``, ``error.png`` and ``mover_error.png`` (and
        ``estimate.png`` with the estimator; their paths are returned); None returns
        the open figures.
    """
    def where(name):
        return None if out_dir is None else Path(out_dir) / name

    r = run.result
    title = run_title(run.meta)
    # the run on one line, the plot on the next: a loaded, controlled run's title
    # is wider than the figure
    paths = [plot_paths({"simulated E": run}, f"{title}\nE path vs desired",
                        where(RUN_PLOTS[0]))]
    fig, ax = plt.subplots(figsize=(6, 3.4))
    ax.plot(r.t, run.e * 1e3)
    ax.set_xlabel("t [s]")
    measure = run.settings.measure
    ax.set_ylabel(f"|E - E_d| [mm], {'ideal' if measure == 'ideal' else 'camera'}")
    ax.set_title(f"{title}\nend-effector error")
    ax.grid(True, alpha=0.3)
    paths.append(_save(fig, where(RUN_PLOTS[1])))
    fig, ax = plt.subplots(figsize=(6, 3.4))
    # um for errors the cascade leaves, mm beyond 1 mm (corrections of curvature or
    # end-effector feedback move the movers that far off the feedforward)
    me = run.mover_error
    scale, unit = (1e3, "mm") if np.nanmax(np.abs(me)) > 1e-3 else (1e6, "um")
    ax.plot(r.t, me[:, 0] * scale, label="mover 1")
    ax.plot(r.t, me[:, 1] * scale, label="mover 2")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"s - s_ff [{unit}]")
    ax.set_title(f"{title}\nmover errors against the feedforward")
    ax.legend()
    ax.grid(True, alpha=0.3)
    paths.append(_save(fig, where(RUN_PLOTS[2])))
    if run.estimate is not None:
        paths.append(plot_estimate(run, where(ESTIMATE_PLOT)))
    return paths


def plot_estimate(run, path: str | Path | None = None):
    """The online estimate of E against the true E: its error with the filter's own
    3-sigma bound (largest axis of the covariance of E), the NEES of E against its
    consistent mean 2 (chi-square, 2 dof), and the estimated load mass.

    Parameters
    ----------
    run : Run
        A run with ``feedback`` "ee" or "observe".
    path : path, optional
        PNG to write; None returns the open figure.
    """
    est = run.estimate
    err = est.error(run.t, run.result.E)
    largest = np.linalg.eigvalsh(est.P_E)[:, -1]
    # no sigma (NaN, not drawn) where even the largest eigenvalue is negative
    sigma = np.sqrt(np.where(largest >= 0.0, largest, np.nan))
    nees = est.nees(run.t, run.result.E)
    fig, axs = plt.subplots(3, 1, figsize=(6.4, 6.4), sharex=True)
    axs[0].semilogy(est.t, np.maximum(err, 1e-9) * 1e6, lw=1, label="|E_est - E|")
    axs[0].semilogy(est.t, 3 * sigma * 1e6, "k--", lw=1, label="3 sigma (filter)")
    axs[0].set_ylabel("[um], log")
    axs[0].legend(fontsize=8, loc="upper right")
    axs[1].semilogy(est.t, np.maximum(nees, 1e-6), lw=0.8)
    axs[1].axhline(2.0, color="k", ls="--", lw=1, label="2: consistent mean")
    axs[1].set_ylabel("NEES of E, log")
    axs[1].legend(fontsize=8, loc="upper right")
    axs[2].plot(est.t, est.mass, lw=1, label="estimated")
    axs[2].axhline(run.settings.load, color="k", ls="--", lw=1, label="true load")
    axs[2].set_ylabel("load mass [kg]")
    axs[2].set_xlabel("t [s]")
    axs[2].legend(fontsize=8, loc="lower right")
    for ax in axs:
        ax.grid(True, which="both", alpha=0.3)
    axs[0].set_title(f"{run_title(run.meta)}\nonline estimate of E (encoders, strain "
                     "gauge" + (", accelerometer" if run.settings.accelerometer else "")
                     + ")")
    return _save(fig, path)


def plot_schedule(mode, toggle: float, path: str | Path | None) -> Path:
    """Q11 and Q21 of the curvature controller over s1 + s2 (the paper's Fig. 8).

    Parameters
    ----------
    mode : FirstMode
        Design tables over s1 + s2 (``sums``, ``Q11``, ``Q21``).
    toggle : float
        s1 + s2 at the toggle [m].
    path : path or None
        PNG to write; None returns the open figure.
    """
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    ax.plot(mode.sums, mode.Q11, label="Q11 (mover 1)")
    ax.plot(mode.sums, mode.Q21, label="Q21 (mover 2)")
    ax.axvline(toggle, color="grey", ls="--", lw=0.8, label="toggle")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("s1 + s2 [m]")
    ax.set_ylabel("input direction of the first mode [-]")
    ax.set_title("Fig. 8: curvature-controller input gains Q11, Q21 over s1 + s2")
    ax.legend()
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_bars(rows: list[dict], key: str, path: str | Path | None, title: str,
              caption: str | None = None, labels: dict | None = None) -> Path:
    """e_rms and e_max bars per trajectory and ``key`` (Figs. 4, 5 and 11).

    Parameters
    ----------
    rows : list of dict
        ``trajectory``, ``key``, ``e_rms``, ``e_max`` [m] and optionally
        ``e_rms_std`` / ``e_max_std`` [m], drawn as error bars.
    key : str
        Row field that makes the groups (e.g. ``"case"``).
    path : path or None
        PNG to write; None returns the open figure.
    title : str
    caption : str, optional
        Printed under the axes (say what the error bars are).
    labels : dict, optional
        Legend name of each ``key`` value.
    """
    trajs = list(dict.fromkeys(r["trajectory"] for r in rows))
    groups = list(dict.fromkeys(r[key] for r in rows))
    labels = labels or {}
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.4))
    w = 0.8 / len(groups)
    for ax, metric in zip(axs, ("e_rms", "e_max")):
        for g_i, g in enumerate(groups):
            vals = [next(r for r in rows if r["trajectory"] == t and r[key] == g)
                    for t in trajs]
            std = [v.get(metric + "_std", 0.0) * 1e3 for v in vals]
            ax.bar(np.arange(len(trajs)) + g_i * w, [v[metric] * 1e3 for v in vals], w,
                   yerr=std if any(std) else None, capsize=2,
                   label=labels.get(g, f"{key} {g}"))
        ax.set_xticks(np.arange(len(trajs)) + w * (len(groups) - 1) / 2, trajs,
                      fontsize=8)
        ax.set_ylabel(f"{metric} of |E - E_d| [mm]")
        log_axis(ax)
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle(title)
    # one legend under both panels: inside, it covered bars (issue 17)
    handles, names = axs[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=len(groups), fontsize=8,
               bbox_to_anchor=(0.5, 0.07 if caption else 0.0))
    fig.tight_layout(rect=(0, 0.16 if caption else 0.09, 1, 1))
    if caption:
        fig.text(0.01, 0.01, caption, fontsize=8, va="bottom")
    return _save(fig, path, tight=False)


def plot_mover_bars(rows: list[dict], path: str | Path | None) -> Path:
    """Mover rms errors, cases 1-3 (Fig. 6).

    Parameters
    ----------
    rows : list of dict
        ``trajectory``, ``case``, ``mover1_e_rms``, ``mover2_e_rms`` [m].
    path : path or None
        PNG to write; None returns the open figure.
    """
    trajs = list(dict.fromkeys(r["trajectory"] for r in rows))
    cases = list(dict.fromkeys(r["case"] for r in rows))
    fig, ax = plt.subplots(figsize=(8.5, 4.4))
    w = 0.8 / (2 * len(cases))
    for c_i, c in enumerate(cases):
        for m in (1, 2):
            vals = [next(r for r in rows if r["trajectory"] == t and r["case"] == c)
                    [f"mover{m}_e_rms"] * 1e6 for t in trajs]
            ax.bar(np.arange(len(trajs)) + (2 * c_i + m - 1) * w, vals, w,
                   label=f"case {c}, mover {m}", hatch="" if m == 1 else "//",
                   color=f"C{c_i}", edgecolor="k", lw=0.4)
    ax.set_xticks(np.arange(len(trajs)) + w * (2 * len(cases) - 1) / 2, trajs)
    ax.set_ylabel("mover e_rms, s - s_ff [um]")
    log_axis(ax)
    ax.set_title("Fig. 6: mover tracking errors, cases 1-3\n(deterministic: one run each, "
                 "no error bars)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(True, axis="y", alpha=0.3)
    return _save(fig, path)


def plot_curvature_runs(runs: dict, path: str | Path | None,
                        title: str = "Fig. 10: line-0.5 with a load unknown to the "
                        "controllers,\nwithout vs with curvature control") -> Path:
    """Curvature, E y error and mover corrections without / with curvature control
    (Fig. 10).

    Parameters
    ----------
    runs : dict
        ``"off"``, ``"p"``, ``"lqr"`` (or legend names) -> Run.
    path : path or None
        PNG to write; None returns the open figure.
    title : str
    """
    fig, axs = plt.subplots(3, 1, figsize=(8, 8.4), sharex=True)
    for i, (key, run) in enumerate(runs.items()):
        label = CURVATURE_LABELS.get(key, key)
        c = f"C{i}"  # one colour per run in all three panels
        axs[0].plot(run.t, run.result.kappa, color=c, label=label)
        axs[1].plot(run.t, (run.result.E[:, 1] - run.E_desired[:, 1]) * 1e3, color=c,
                    label=label)
        if run.s_cc is not None and np.any(run.s_cc):
            axs[2].plot(run.t, run.s_cc[:, 0] * 1e3, color=c, label=f"{label}, mover 1")
            axs[2].plot(run.t, run.s_cc[:, 1] * 1e3, "--", color=c,
                        label=f"{label}, mover 2")
    axs[0].set_ylabel("gauge curvature kappa [1/m]")
    axs[1].set_ylabel("E_y - E_y,desired [mm]")
    axs[2].set_ylabel("mover correction s_cc [mm]")
    axs[2].set_xlabel("t [s]")
    axs[0].set_title(title)
    for ax in axs:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_curvature_bars(rows: list[dict], path: str | Path | None,
                        caption: str | None = None) -> Path:
    """e_rms / e_max without, with P and with LQR curvature control (Fig. 11).

    Parameters
    ----------
    rows : list of dict
        As for :func:`plot_bars`, with ``load`` [kg] and ``curvature``.
    path : path or None
        PNG to write; None returns the open figure.
    caption : str, optional
        What the error bars are.
    """
    labelled = [dict(r, trajectory=f"{r['trajectory']}" + (f" +{r['load']:g} kg"
                                                             if r["load"] else ""))
                for r in rows]
    return plot_bars(labelled, "curvature", path,
                     "Fig. 11: E errors without and with curvature control (camera)",
                     caption, CURVATURE_LABELS)


def plot_headline(runs: dict, title: str, path: str | Path | None,
                  magnification: float | str = "auto", window=None) -> Path:
    """The demo's figure: paths with the deviation magnified next to |E - E_d| over
    time on a log axis.

    Parameters
    ----------
    runs : dict of label -> Run
        Same trajectory; the first one's desired path is drawn.
    title : str
        Figure title: what is compared.
    path : path or None
        PNG to write; None returns the open figure.
    magnification : float or "auto"
        Factor on the deviation from the desired path (shown on the figure).
    window : (float, float), optional
        Motion window [s], shaded on the error axis.
    """
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.8),
                                   gridspec_kw={"width_ratios": [1, 1.35]})
    m = _path_panel(ax0, runs, magnification)
    ax0.set_title(f"E path, deviation from the desired path magnified x{m:g}",
                  fontsize=10)
    for label, run in runs.items():
        ax1.semilogy(run.t, np.maximum(run.e * 1e3, _LOG_FLOOR_MM * 0.1), lw=1.2,
                     label=label)
    if window is not None:
        ax1.axvspan(*window, color="0.9", label="motion")
    ax1.set_ylim(bottom=_LOG_FLOOR_MM)
    ax1.set_xlabel("t [s]")
    ax1.set_ylabel("|E - E_d| [mm]")
    ax1.set_title("end-effector error (true scale, log axis)", fontsize=10)
    ax1.grid(True, which="both", alpha=0.3)
    # one legend under both panels, none over the data
    handles, names = [], []
    for ax in (ax0, ax1):
        for h, n in zip(*ax.get_legend_handles_labels()):
            if n not in names:
                handles.append(h)
                names.append(n)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=9)
    return _save(fig, path, tight=False)

"""Figures (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_frequencies_over_stroke(sums: np.ndarray, freqs: np.ndarray, toggle: float,
                                 path: str | Path) -> Path:
    """f1..fn with movers locked over s1 + s2."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for k in range(freqs.shape[1]):
        ax.plot(sums, freqs[:, k], label=f"f{k + 1}")
    ax.axvline(toggle, color="grey", ls="--", lw=0.8, label="toggle")
    ax.set_xlabel("s1 + s2 [m]")
    ax.set_ylabel("frequency [Hz]")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    return _save(fig, path)


def plot_motion_response(result, path: str | Path, E_desired: np.ndarray | None = None
                         ) -> Path:
    """E path, gauge curvature and modal coordinates of a simulation."""
    fig, axs = plt.subplots(1, 3, figsize=(13, 3.6))
    axs[0].plot(result.E[:, 0], result.E[:, 1], label="E (simulated)")
    if E_desired is not None:
        axs[0].plot(E_desired[:, 0], E_desired[:, 1], "--", label="E (desired)")
    axs[0].set_xlabel("x [m]")
    axs[0].set_ylabel("y [m]")
    axs[0].axis("equal")
    axs[0].legend()
    axs[1].plot(result.t, result.kappa)
    axs[1].set_xlabel("t [s]")
    axs[1].set_ylabel("gauge curvature [1/m]")
    axs[2].plot(result.t, result.q_modal)
    axs[2].set_xlabel("t [s]")
    axs[2].set_ylabel("elastic coordinates [-]")
    for ax in axs:
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_feedforward(ff, path: str | Path) -> Path:
    """Mover positions, velocities, forces and currents of a feedforward."""
    fig, axs = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for ax, key, label in ((axs[0, 0], "s", "s [m]"), (axs[0, 1], "v", "v [m/s]"),
                           (axs[1, 0], "F", "F [N]"), (axs[1, 1], "i", "i [A]")):
        y = getattr(ff, key)
        ax.plot(ff.t, y[:, 0], label="mover 1")
        ax.plot(ff.t, y[:, 1], label="mover 2")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axs[0, 0].legend()
    axs[0, 0].set_title(f"{ff.model} feedforward, {ff.trajectory}")
    for ax in axs[1]:
        ax.set_xlabel("t [s]")
    return _save(fig, path)


def plot_run(run, out_dir: str | Path) -> list[Path]:
    """E path vs desired, E error over time and mover errors of a closed-loop run."""
    out = Path(out_dir)
    r = run.result
    title = f"case {run.meta.get('case')}, {run.meta.get('trajectory')}"
    fig, ax = plt.subplots(figsize=(5, 4.5))
    ax.plot(run.E_desired[:, 0], run.E_desired[:, 1], "k--", lw=1, label="desired")
    ax.plot(r.E[:, 0], r.E[:, 1], label="simulated")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.axis("equal")
    ax.legend()
    ax.set_title(title)
    paths = [_save(fig, out / "path.png")]
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(r.t, run.e * 1e3)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|E - E_d| [mm]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    paths.append(_save(fig, out / "error.png"))
    fig, ax = plt.subplots(figsize=(6, 3.2))
    me = run.mover_error * 1e6
    ax.plot(r.t, me[:, 0], label="mover 1")
    ax.plot(r.t, me[:, 1], label="mover 2")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("s - s_ff [um]")
    ax.legend()
    ax.grid(True, alpha=0.3)
    paths.append(_save(fig, out / "mover_error.png"))
    return paths


def plot_schedule(mode, toggle: float, path: str | Path) -> Path:
    """Q11 and Q21 of the curvature controller over s1 + s2 (the paper's Fig. 8)."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(mode.sums, mode.Q11, label="Q11 (mover 1)")
    ax.plot(mode.sums, mode.Q21, label="Q21 (mover 2)")
    ax.axvline(toggle, color="grey", ls="--", lw=0.8, label="toggle")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("s1 + s2 [m]")
    ax.set_ylabel("gain [-]")
    ax.legend()
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_paths(runs: dict, title: str, path: str | Path) -> Path:
    """Desired and simulated E paths of several runs (Figs. 3 and 9)."""
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    first = next(iter(runs.values()))
    ax.plot(first.E_desired[:, 0], first.E_desired[:, 1], "k--", lw=1, label="desired")
    for label, run in runs.items():
        ax.plot(run.result.E[:, 0], run.result.E[:, 1], label=label)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.axis("equal")
    ax.set_title(title)
    ax.legend()
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_bars(rows: list[dict], key: str, path: str | Path, title: str) -> Path:
    """e_rms and e_max bars per trajectory and ``key`` (Figs. 4 and 5)."""
    trajs = list(dict.fromkeys(r["trajectory"] for r in rows))
    groups = list(dict.fromkeys(r[key] for r in rows))
    fig, axs = plt.subplots(1, 2, figsize=(11, 3.8))
    w = 0.8 / len(groups)
    for ax, metric in zip(axs, ("e_rms", "e_max")):
        for g_i, g in enumerate(groups):
            vals = [next(r for r in rows if r["trajectory"] == t and r[key] == g)
                    for t in trajs]
            ax.bar(np.arange(len(trajs)) + g_i * w, [v[metric] * 1e3 for v in vals], w,
                   yerr=[v.get(metric + "_std", 0.0) * 1e3 for v in vals],
                   label=f"{key} {g}")
        ax.set_xticks(np.arange(len(trajs)) + w * (len(groups) - 1) / 2, trajs)
        ax.set_ylabel(f"{metric} [mm]")
        ax.set_yscale("log")
        ax.grid(True, axis="y", alpha=0.3)
    axs[0].legend()
    fig.suptitle(title)
    return _save(fig, path)


def plot_mover_bars(rows: list[dict], path: str | Path) -> Path:
    """Mover rms errors, cases 1-3 (Fig. 6)."""
    trajs = list(dict.fromkeys(r["trajectory"] for r in rows))
    cases = list(dict.fromkeys(r["case"] for r in rows))
    fig, ax = plt.subplots(figsize=(8, 3.8))
    w = 0.8 / (2 * len(cases))
    for c_i, c in enumerate(cases):
        for m in (1, 2):
            vals = [next(r for r in rows if r["trajectory"] == t and r["case"] == c)
                    [f"mover{m}_e_rms"] * 1e6 for t in trajs]
            ax.bar(np.arange(len(trajs)) + (2 * c_i + m - 1) * w, vals, w,
                   label=f"case {c}, mover {m}")
    ax.set_xticks(np.arange(len(trajs)) + w * (2 * len(cases) - 1) / 2, trajs)
    ax.set_ylabel("mover e_rms [um]")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    ax.grid(True, axis="y", alpha=0.3)
    return _save(fig, path)


def plot_curvature_runs(runs: dict, path: str | Path) -> Path:
    """Curvature, E y error and mover corrections without / with curvature control
    (Fig. 10)."""
    fig, axs = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for label, run in runs.items():
        axs[0].plot(run.t, run.result.kappa, label=label)
        axs[1].plot(run.t, (run.result.E[:, 1] - run.E_desired[:, 1]) * 1e3, label=label)
        if run.s_cc is not None and np.any(run.s_cc):
            axs[2].plot(run.t, run.s_cc[:, 0] * 1e3, label=f"{label}, mover 1")
            axs[2].plot(run.t, run.s_cc[:, 1] * 1e3, "--", label=f"{label}, mover 2")
    axs[0].set_ylabel("kappa [1/m]")
    axs[1].set_ylabel("E_y error [mm]")
    axs[2].set_ylabel("s_cc [mm]")
    axs[2].set_xlabel("t [s]")
    for ax in axs:
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_curvature_bars(rows: list[dict], path: str | Path) -> Path:
    """e_rms / e_max without, with P and with LQR curvature control (Fig. 11)."""
    labelled = [dict(r, trajectory=f"{r['trajectory']}" + (f" +{r['load']:g} kg"
                                                             if r["load"] else ""))
                for r in rows]
    return plot_bars(labelled, "curvature", path, "Fig. 11: curvature control")

"""Workspace of the end effector in the working assembly mode, coloured by the first
elastic frequency with free movers.

The linkage's shape depends on the mover distance d = c1 - c2 - (s1 + s2) only, and d
fixes E_y (E_y = L sin alpha1 with alpha1 a function of d): the toggle (d = sqrt(a^2 -
b^2), E_y = -b L / a) and the stretched pose (d = a + b, E_y = 0) are horizontal lines,
and so are the bands of equal frequency. The movers' stroke cuts the band left and
right. The frequency is therefore computed on a short grid of s1 + s2 and interpolated,
which keeps the whole figure to a few seconds.
"""

from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patheffects  # noqa: E402

from ..exceptions import ParameterError  # noqa: E402
from ..models import kinematics  # noqa: E402
from ..models.parameters import ManipulatorParameters  # noqa: E402

__all__ = ["WorkspaceMap", "workspace_map", "plot_workspace", "parse_path",
           "TRAJECTORY_STYLES"]

#: distance of the frequency grid's ends from the stretched pose and the toggle [m]
_END_MARGIN = 0.005
#: line styles of the paper's trajectories
TRAJECTORY_STYLES = {"line-0.5": ("w", "-", 2.0), "ellipse-2": ("w", "-", 2.0)}


@dataclass(frozen=True)
class WorkspaceMap:
    """End-effector grid with its inverse kinematics.

    Attributes
    ----------
    x, y : ndarray, shape (nx,), (ny,)
        Grid of E [m].
    s1, s2, d : ndarray, shape (ny, nx)
        Mover positions and mover distance [m] (NaN where the loop cannot close).
    reachable : ndarray of bool, shape (ny, nx)
        Working mode and both movers in the stroke.
    f1 : ndarray, shape (ny, nx)
        First elastic frequency with free movers [Hz] (NaN outside ``reachable``).
    sums, f1_sums : ndarray
        The s1 + s2 grid [m] and its frequencies [Hz] that ``f1`` interpolates.
    """

    x: np.ndarray
    y: np.ndarray
    s1: np.ndarray
    s2: np.ndarray
    d: np.ndarray
    reachable: np.ndarray
    f1: np.ndarray
    sums: np.ndarray
    f1_sums: np.ndarray


def workspace_map(params: ManipulatorParameters, nx: int = 240, ny: int = 160,
                  n_freq: int = 9) -> WorkspaceMap:
    """Reachable region, mover positions and free-mover f1 on an E grid.

    Parameters
    ----------
    params : ManipulatorParameters
    nx, ny : int
        Grid points in x and y.
    n_freq : int
        Poses of s1 + s2 at which the linearised model is solved (about 0.3 s each).
    """
    for name, v, lo in (("nx", nx, 2), ("ny", ny, 2), ("n_freq", n_freq, 2)):
        if not (isinstance(v, int) and v >= lo):
            raise ParameterError(f"{name} = {v!r} must be an integer >= {lo}")
    from ..models.linear import free_frequencies_over_stroke

    ll, sl, r = params.long_link, params.short_link, params.rails
    L = ll.length
    a, b = ll.joint_position, sl.length
    y_tog = -b * L / a
    # P1 spans the stroke of rail 1 and the link leans left: E_x = P1_x - L |cos|
    x_hi = r.center1 + r.stroke - L * np.sqrt(1.0 - (y_tog / L) ** 2)
    x = np.linspace(r.center1 - r.stroke - L - 0.02, x_hi + 0.02, nx)
    y = np.linspace(y_tog - 0.02, 0.0, ny)
    X, Y = np.meshgrid(x, y)
    s1, s2, d = _inverse_grid(params, X, Y)
    span = r.center1 - r.center2
    d_rev = kinematics.toggle_distance(params)
    ok = (np.abs(s1) <= r.stroke) & (np.abs(s2) <= r.stroke) & (d > d_rev) & (d < a + b)
    sums = np.linspace(span - (a + b) + _END_MARGIN, span - d_rev - _END_MARGIN, n_freq)
    f_s = free_frequencies_over_stroke(params, sums, n=1)[:, 0]
    f1 = np.where(ok, np.interp(s1 + s2, sums, f_s), np.nan)
    return WorkspaceMap(x, y, s1, s2, d, ok, f1, sums, f_s)


def _inverse_grid(params: ManipulatorParameters, X: np.ndarray, Y: np.ndarray):
    """s1, s2 and d of the working mode on a grid, NaN where the loop cannot close
    (the same closed form as :func:`kinematics.inverse`, without its errors)."""
    ll, r = params.long_link, params.rails
    a, b, L = ll.joint_position, params.short_link.length, ll.length
    with np.errstate(invalid="ignore"):
        sa = Y / L
        ca = -np.sqrt(1.0 - sa**2)
        P1x = X - L * ca
        Jx, Jy = P1x + a * ca, a * sa
        P2x = Jx - np.sqrt(b * b - Jy * Jy)
    bad = ~(Y < 0) | ~(np.abs(Jy) < b)
    s1 = np.where(bad, np.nan, r.center1 - P1x)
    s2 = np.where(bad, np.nan, P2x - r.center2)
    return s1, s2, np.where(bad, np.nan, P1x - P2x)


def parse_path(text: str) -> np.ndarray:
    """Points ``"x,y;x,y;..."`` [m] as an (n, 2) array.

    Parameters
    ----------
    text : str
        Points separated by ``;``, coordinates by ``,`` [m].

    Raises
    ------
    ValueError
        Naming the entry that is not an x,y pair of numbers.
    """
    pts = []
    for item in text.replace(" ", "").strip(";").split(";"):
        try:
            xs, ys = item.split(",")
            pts.append((float(xs), float(ys)))
        except ValueError:
            raise ParameterError(f"path point {item!r} must be 'x,y' in metres, points "
                             "separated by ';' (e.g. '-0.6,-0.5;-0.75,-0.25')") from None
    if not pts or not np.all(np.isfinite(pts)):
        raise ParameterError(f"path {text!r} must hold finite points 'x,y;x,y;...' [m]")
    return np.array(pts)


def plot_workspace(params: ManipulatorParameters, path: str | os.PathLike | None = None,
                   user_paths: dict[str, np.ndarray] | None = None, *,
                   wmap: WorkspaceMap | None = None, progress: bool = False, ax=None):
    """Workspace figure: reachable region coloured by f1 (free movers), stroke limits,
    toggle and stretched boundaries, the paper's three trajectories and user paths.

    Parameters
    ----------
    params : ManipulatorParameters
    path : path, optional
        Write a PNG (and close the figure); else return the figure.
    user_paths : dict of label -> (n, 2) array, optional
        Extra E paths [m]; points outside the reachable region are marked x.
    wmap : WorkspaceMap, optional
        Precomputed map (default: :func:`workspace_map`).
    progress : bool
        Print what is computed and how long it took.
    ax : matplotlib Axes, optional
        Draw into this axes (the figure is returned, not written).
    """
    from ..inversion.trajectories import TRAJECTORY_NAMES, get_trajectory

    t0 = time.perf_counter()
    if wmap is None:
        wmap = workspace_map(params)
        if progress:
            print(f"workspace: f1 with free movers at {wmap.sums.size} poses, "
                  f"{time.perf_counter() - t0:.1f} s")
    ll, r = params.long_link, params.rails
    a, b = ll.joint_position, params.short_link.length
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7.0, 6.4), layout="constrained")
    else:
        fig = ax.figure
    mesh = ax.pcolormesh(wmap.x, wmap.y, wmap.f1, shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="f1, first elastic frequency, free movers [Hz]",
                 shrink=0.75)
    X, Y = np.meshgrid(wmap.x, wmap.y)
    handles = []
    for s, colour, name in ((wmap.s1, "tab:blue", "s1"), (wmap.s2, "tab:orange", "s2")):
        ax.contour(X, Y, s, levels=[-r.stroke, r.stroke], colors=colour,
                   linestyles="--", linewidths=1.2)
        handles.append(plt.Line2D([], [], color=colour, ls="--",
                                  label=f"{name} = +-{r.stroke:g} m (stroke limit)"))
    y_tog = -b * ll.length / a
    for yv, style, label in ((y_tog, ("tab:purple", ":"), f"toggle, E_y = {y_tog:.3f} m"),
                             (0.0, ("k", "-."), "stretched pose, E_y = 0 (rails)")):
        ax.axhline(yv, color=style[0], ls=style[1], lw=1.5)
        handles.append(plt.Line2D([], [], color=style[0], ls=style[1], label=label))
    # the two lines share one path (0.5 s and 2 s): one curve, one legend entry
    drawn: dict[bytes, list[str]] = {}
    for name in TRAJECTORY_NAMES:
        traj = get_trajectory(name)
        E = traj.position(np.linspace(*traj.window, 200))
        drawn.setdefault(np.round(E, 9).tobytes(), [E]).append(name)
    for E, *names in drawn.values():
        c, ls, lw = TRAJECTORY_STYLES.get(names[0], ("k", "-", 1.5))
        line, = ax.plot(E[:, 0], E[:, 1], color=c, ls=ls, lw=lw,
                        label=" and ".join(names) + " (paper)"
                        + (", same path" if len(names) > 1 else ""),
                        path_effects=[patheffects.withStroke(linewidth=lw + 1.5,
                                                             foreground="k")])
        handles.append(line)
    for label, pts in (user_paths or {}).items():
        pts = np.asarray(pts, dtype=float)
        line, = ax.plot(pts[:, 0], pts[:, 1], "o-", color="tab:red", ms=3, lw=1.5,
                        label=label)
        handles.append(line)
        s1, s2, d = _inverse_grid(params, pts[:, 0], pts[:, 1])
        inside = (np.abs(s1) <= r.stroke) & (np.abs(s2) <= r.stroke) & \
            (d > kinematics.toggle_distance(params)) & (d < a + b)
        if not inside.all():
            out, = ax.plot(pts[~inside, 0], pts[~inside, 1], "x", color="tab:red", ms=9,
                           mew=2, label=f"{label}: outside the workspace")
            handles.append(out)
            # a point beyond the axes' limits shows neither line nor cross
            first = pts[~inside][0]
            warnings.warn(f"{label}: {int((~inside).sum())} of {len(pts)} points outside "
                          f"the workspace (crossed in the figure within its axes), the "
                          f"first ({first[0]:g}, {first[1]:g}) m", stacklevel=2)
    ax.set_xlim(wmap.x[0], wmap.x[-1])
    ax.set_ylim(wmap.y[0], 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("E_x [m]")
    ax.set_ylabel("E_y [m]")
    ax.set_title("Workspace of E in the working mode, coloured by f1 with free movers\n"
                 "(f1 depends on the mover distance only, hence on E_y)", fontsize=10)
    # below the axes: the region fills the plot
    fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=8)
    if not own or path is None:
        return fig
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    if progress:
        print(f"workspace figure {path}: {time.perf_counter() - t0:.1f} s")
    return path

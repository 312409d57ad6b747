"""Drawing and animation of the manipulator from a recorded run (matplotlib, Agg).

One frame shows the rails with their stroke, both movers, the rigid short link, the
long link's deformed axis (bending magnified, the factor on the figure; P1, J and E at
their true positions, see :mod:`.geometry`), J, E, the strain-gauge position, the
desired path, E's trace so far, the toggle line, the time and the current |E - E_d|,
and below it |E - E_d| over the whole run with a cursor.

GIF is written through Pillow (installed with matplotlib); MP4 needs ffmpeg on the
PATH and fails with one clear line where it is missing.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from .._checks import is_real  # noqa: E402
from ..exceptions import LambdaExuError, ParameterError  # noqa: E402
from ..models.parameters import ManipulatorParameters  # noqa: E402
from ..storage import load_npz  # noqa: E402
from .geometry import (MechanismFrames, magnified_axis, mechanism_frames,  # noqa: E402
                       stroke_limits, toggle_height)

__all__ = ["AnimationError", "RunRecord", "MechanismDrawing", "auto_magnification",
           "check_animation_file", "frame_indices", "snapshot", "animate_run",
           "DEFAULT_FPS"]

#: frames per second of animations (smooth enough for a 0.5 s motion, small files)
DEFAULT_FPS = 25
#: the automatic magnification draws the largest bending deviation this large [m]
_AUTO_DEFLECTION = 0.05
_MOVER_SIZE = (0.08, 0.035)  # drawn mover block, width x height [m]


class AnimationError(LambdaExuError, RuntimeError):
    """An animation cannot be written (e.g. MP4 without ffmpeg)."""


@dataclass(frozen=True)
class RunRecord:
    """The signals a drawing needs, from a closed-loop :class:`Run`, a run folder or a
    plain :class:`SimulationResult`.

    Attributes
    ----------
    params : ManipulatorParameters
    t : ndarray, shape (n,)
        Time [s].
    s, E : ndarray, shape (n, 2)
        Mover positions and end-effector position [m].
    q_modal : ndarray, shape (n, n_modes)
        Elastic coordinates (zero columns: rigid link).
    E_desired : ndarray, shape (n, 2) or None
        Desired E [m].
    label : str
        What the run is (case, trajectory, load), for titles.
    meta : dict
        The run's meta record (settings, parameters, versions).
    """

    params: ManipulatorParameters
    t: np.ndarray
    s: np.ndarray
    E: np.ndarray
    q_modal: np.ndarray
    E_desired: np.ndarray | None = None
    label: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def error(self) -> np.ndarray | None:
        """|E - E_d| [m], or None without a desired path."""
        if self.E_desired is None:
            return None
        return np.linalg.norm(self.E - self.E_desired, axis=1)

    @staticmethod
    def _params(meta: dict) -> ManipulatorParameters:
        # the drawing shows the simulated system: the plant where a run records one
        # apart from the model its controllers were designed on
        for key in ("plant", "params"):
            if key in meta:
                return ManipulatorParameters.from_dict(meta[key])
        return ManipulatorParameters()

    @staticmethod
    def _label(meta: dict) -> str:
        if "case" not in meta:
            return ""
        settings = meta.get("settings", {})
        parts = [f"case {meta['case']}", str(meta.get("trajectory", ""))]
        if settings.get("load"):
            parts.append(f"+{settings['load']:g} kg load")
        if settings.get("curvature", "off") != "off":
            parts.append(f"curvature {str(settings['curvature']).upper()}")
        if settings.get("feedback", "off") == "ee":
            parts.append("end-effector feedback")
        return ", ".join(p for p in parts if p)

    @classmethod
    def from_run(cls, run) -> "RunRecord":
        """From a closed-loop run.

        Parameters
        ----------
        run : Run
            Its ``meta`` holds the parameters (the plant's where it records one).
        """
        r = run.result
        return cls(cls._params(run.meta), r.t, r.s, r.E, r.q_modal, run.E_desired,
                   cls._label(run.meta), dict(run.meta))

    @classmethod
    def from_result(cls, result, params: ManipulatorParameters | None = None,
                    E_desired: np.ndarray | None = None, label: str = "") -> "RunRecord":
        """From a plain simulation.

        Parameters
        ----------
        result : SimulationResult
        params : ManipulatorParameters, optional
            Default: from ``result.meta``, else the reference rig.
        E_desired : ndarray, shape (n, 2), optional
            Desired E [m] (enables the error display).
        label : str
            What the run is, for titles.
        """
        return cls(cls._params(result.meta) if params is None else params, result.t,
                   result.s, result.E, result.q_modal, E_desired, label, dict(result.meta))

    @classmethod
    def load(cls, run_dir: str | os.PathLike) -> "RunRecord":
        """From a run file.

        Parameters
        ----------
        run_dir : path
            Folder written by ``Run.save`` (``run.npz`` with ``meta``), or the
            ``run.npz`` itself.

        Raises
        ------
        ValueError
            No run file there, or one without the signals a drawing needs.
        """
        path = Path(run_dir)
        path = path / "run.npz" if path.is_dir() else path
        if not path.is_file():
            raise ParameterError(f"run folder {run_dir!s} holds no run.npz (write one with "
                             "Run.save or lambda-exu simulate --out DIR)")
        arrays, meta = load_npz(path)
        missing = {"t", "s", "E", "q_modal"} - set(arrays)
        if missing:
            raise ParameterError(f"{path} lacks {sorted(missing)}: not a closed-loop run file")
        return cls(cls._params(meta), arrays["t"], arrays["s"], arrays["E"],
                   arrays["q_modal"], arrays.get("E_desired"), cls._label(meta), meta)


def _record(run) -> RunRecord:
    if isinstance(run, RunRecord):
        return run
    if isinstance(run, (str, os.PathLike)):
        return RunRecord.load(run)
    if hasattr(run, "result") and hasattr(run, "E_desired"):
        return RunRecord.from_run(run)
    if hasattr(run, "q_modal"):
        return RunRecord.from_result(run)
    raise TypeError(f"cannot draw a {type(run).__name__}: pass a Run, a run folder, a "
                    "SimulationResult or a RunRecord")


def auto_magnification(frames: MechanismFrames, joint_position: float) -> float:
    """Factor (1, 2, 5 x 10^k, at least 1, nearest on a log scale) that draws the
    largest deviation of the axis from its chord P1-J-E over the run about 5 cm.

    Parameters
    ----------
    frames : MechanismFrames
    joint_position : float
        Distance P1-J along the link [m].
    """
    dev = np.abs(magnified_axis(frames, joint_position, 2.0) - frames.axis).max()
    if not dev > 0:
        return 1.0
    raw = _AUTO_DEFLECTION / dev
    if raw <= 1.0:
        return 1.0
    k = np.floor(np.log10(raw))
    cands = np.array([1.0, 2.0, 5.0, 10.0]) * 10**k
    return float(cands[np.argmin(np.abs(np.log(cands / raw)))])


def frame_indices(t: np.ndarray, fps: float = DEFAULT_FPS, speed: float = 1.0,
                t_range: tuple[float, float] | None = None) -> np.ndarray:
    """Indices into ``t`` of the animation frames: one every ``speed / fps`` seconds of
    simulated time (nearest sample).

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times of the run [s], increasing.
    fps : float
        Frames per second of the animation.
    speed : float
        Simulated seconds per second of animation.
    t_range : (float, float), optional
        Part of the run [s]; default the whole run.
    """
    if not (fps > 0 and speed > 0):
        raise ParameterError(f"fps = {fps!r} and speed = {speed!r} must be > 0")
    t0, t1 = (float(t[0]), float(t[-1])) if t_range is None else map(float, t_range)
    if not (t[0] <= t0 < t1 <= t[-1] + 1e-12):
        raise ParameterError(f"t_range = ({t0}, {t1}) s must be increasing inside the run "
                         f"[{t[0]:g}, {t[-1]:g}] s")
    want = np.arange(t0, t1 + 1e-9, speed / fps)
    return np.unique(np.clip(np.searchsorted(t, want - 0.5 * (t[1] - t[0])), 0,
                             t.size - 1))


class MechanismDrawing:
    """The artists of one mechanism drawing on an axes, updated per frame.

    Parameters
    ----------
    record : RunRecord
    ax : matplotlib Axes
        Axes of the mechanism.
    magnification : float or "auto"
        Factor on the axis' deviation from its chord P1-J-E.
    error_ax : matplotlib Axes, optional
        Axes for |E - E_d| over time with a cursor.
    """

    def __init__(self, record: RunRecord, ax, magnification: float | str = "auto",
                 error_ax=None) -> None:
        p = record.params
        self.record = record
        self.frames = mechanism_frames(p, record.t, record.s, record.E, record.q_modal)
        a = p.long_link.joint_position
        if magnification == "auto":
            magnification = auto_magnification(self.frames, a)
        self.magnification = float(magnification)
        self.axis = magnified_axis(self.frames, a, self.magnification)
        fr = self.frames
        self._x = fr.x
        self.gauge_x = p.gauge.position
        self.ax = ax
        # static parts: rails with the stroke, toggle line, desired path
        (r1, r2) = stroke_limits(p)
        for k, (lo, hi) in enumerate((r1, r2)):
            ax.plot([lo, hi], [0, 0], color="0.35", lw=3, solid_capstyle="butt",
                    label="rails (stroke)" if k == 0 else None, zorder=1)
            ax.plot([lo, lo, np.nan, hi, hi], [-0.03, 0.03, np.nan, -0.03, 0.03],
                    color="0.35", lw=1.2, zorder=1)
        y_tog = toggle_height(p)
        ax.axhline(y_tog, color="tab:purple", ls=":", lw=1.2,
                   label=f"toggle line (E_y = {y_tog:.3f} m)")
        if record.E_desired is not None:
            ax.plot(record.E_desired[:, 0], record.E_desired[:, 1], "k--", lw=1,
                    label="desired path", zorder=2)
        # moving parts
        w, h = _MOVER_SIZE
        self.movers = [Rectangle((0, 0), w, h, fc=c, ec="k", lw=0.8, zorder=4)
                       for c in ("tab:blue", "tab:green")]
        for m in self.movers:
            ax.add_patch(m)
        self.short_link, = ax.plot([], [], color="tab:green", lw=3, zorder=3,
                                   label="short link (rigid)")
        self.long_link, = ax.plot([], [], color="tab:blue", lw=2.5, zorder=3,
                                  label=f"long link (bending x{self.magnification:g})")
        self.trace, = ax.plot([], [], color="tab:red", lw=1, zorder=2, label="E trace")
        self.J, = ax.plot([], [], "o", ms=6, mfc="white", mec="k", zorder=5,
                          label="J (link joint)")
        self.E, = ax.plot([], [], "o", ms=7, color="tab:red", mec="k", zorder=6,
                          label="E (end effector)")
        self.gauge, = ax.plot([], [], "s", ms=6, color="tab:orange", mec="k", zorder=5,
                              label=f"strain gauge ({self.gauge_x:g} m from P1)")
        # outside the data area, under the legend
        self.text = ax.text(1.02, 0.0, "", transform=ax.transAxes, fontsize=9,
                            family="monospace", va="bottom", ha="left",
                            bbox=dict(fc="white", ec="0.7", alpha=0.9))
        pts = np.concatenate([self.axis.reshape(-1, 2), fr.P2, np.array(r1 + r2)[:, None]
                              * [1, 0]])
        if record.E_desired is not None:
            pts = np.concatenate([pts, record.E_desired])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        ax.set_xlim(lo[0] - 0.05, hi[0] + 0.05)
        ax.set_ylim(min(lo[1], y_tog) - 0.05, max(hi[1], 0.0) + 0.06)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, alpha=0.25)
        # beside the axes: inside, it would cover rails or paths of some run
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8,
                  title=f"bending magnified x{self.magnification:g}\n"
                  "(P1, J, E at true positions)", title_fontsize=8)
        self.cursor = None
        self.error_ax = error_ax
        e = record.error
        if error_ax is not None and e is not None:
            error_ax.semilogy(record.t, e * 1e3, color="tab:red", lw=1)
            # below 1 um is the integrator's round-off at rest, not tracking
            error_ax.set_ylim(bottom=max(1e-3, 0.5 * e.min() * 1e3))
            error_ax.set_xlabel("t [s]")
            error_ax.set_ylabel("|E - E_d| [mm]")
            error_ax.grid(True, which="both", alpha=0.25)
            self.cursor = error_ax.axvline(record.t[0], color="k", lw=1)

    @property
    def figure(self):
        """The matplotlib figure the drawing is on."""
        return self.ax.figure

    def savefig(self, path: str | os.PathLike, **kw) -> Path:
        """Write the figure (``snapshot(run, t)`` without a path returned a drawing that
        could not).

        Parameters
        ----------
        path : path
            Image file (PNG, PDF, ... by its suffix).
        **kw
            Keywords of matplotlib's ``Figure.savefig``, e.g. ``dpi``.

        Returns
        -------
        Path
            ``path``.
        """
        path = Path(path)
        self.figure.savefig(path, **kw)
        return path

    def update(self, k: int) -> list:
        """Draw one sample of the run; returns the changed artists.

        Parameters
        ----------
        k : int
            Sample index into the record's time grid.
        """
        fr, rec = self.frames, self.record
        w, h = _MOVER_SIZE
        for m, P in zip(self.movers, (fr.P1[k], fr.P2[k])):
            m.set_xy((P[0] - w / 2, P[1] - h / 2))
        self.short_link.set_data([fr.P2[k, 0], fr.J[k, 0]], [fr.P2[k, 1], fr.J[k, 1]])
        self.long_link.set_data(self.axis[k, :, 0], self.axis[k, :, 1])
        self.J.set_data([fr.J[k, 0]], [fr.J[k, 1]])
        self.E.set_data([fr.E[k, 0]], [fr.E[k, 1]])
        g = np.array([np.interp(self.gauge_x, self._x, self.axis[k, :, c])
                      for c in range(2)])
        self.gauge.set_data([g[0]], [g[1]])
        self.trace.set_data(fr.E[:k + 1, 0], fr.E[:k + 1, 1])
        txt = f"t = {rec.t[k]:6.3f} s"
        e = rec.error
        if e is not None:
            txt += f"\n|E - E_d| = {e[k] * 1e3:7.3f} mm"
        self.text.set_text(txt)
        changed = [*self.movers, self.short_link, self.long_link, self.J, self.E,
                   self.gauge, self.trace, self.text]
        if self.cursor is not None:
            self.cursor.set_xdata([rec.t[k], rec.t[k]])
            changed.append(self.cursor)
        return changed


def _figure(record: RunRecord, magnification, error_panel: bool, figsize):
    if error_panel and record.E_desired is not None:
        fig, (ax, eax) = plt.subplots(2, 1, figsize=figsize,
                                      gridspec_kw={"height_ratios": [3.2, 1]})
    else:
        fig, ax = plt.subplots(figsize=(figsize[0], figsize[1] * 0.76))
        eax = None
    drawing = MechanismDrawing(record, ax, magnification, eax)
    title = "lambda manipulator" + (f": {record.label}" if record.label else "")
    ax.set_title(title, fontsize=10)
    # room on the right for the legend (tight_layout ignores it)
    fig.subplots_adjust(left=0.08, right=0.70, bottom=0.1, top=0.93, hspace=0.3)
    return fig, drawing


def snapshot(run, t: float, path: str | os.PathLike | None = None, ax=None, *,
             magnification: float | str = "auto", dpi: int = 100,
             error_panel: bool = False):
    """The mechanism at time ``t`` [s] (nearest sample).

    Parameters
    ----------
    run : Run, run folder, SimulationResult or RunRecord
    t : float
        Time [s], inside the run.
    path : path, optional
        Write a PNG here (and close the figure).
    ax : matplotlib Axes, optional
        Draw into this axes instead of a new figure.
    magnification : float or "auto"
        Factor on the bending (see :mod:`.geometry`).
    dpi : int
        Resolution of the PNG.
    error_panel : bool
        |E - E_d| over time below the mechanism (new figures only).

    Returns
    -------
    MechanismDrawing, or the written path when ``path`` is given.
    """
    rec = _record(run)
    if not is_real(t):  # a string compared with the times raised numpy's UFuncTypeError
        raise ParameterError(f"t = {t!r} must be a number [s], not {type(t).__name__}")
    if not rec.t[0] <= t <= rec.t[-1]:
        raise ParameterError(f"t = {t} s is outside the run [{rec.t[0]:g}, {rec.t[-1]:g}] s")
    k = int(np.argmin(np.abs(rec.t - t)))
    if ax is not None:
        drawing = MechanismDrawing(rec, ax, magnification)
        drawing.update(k)
        return drawing
    fig, drawing = _figure(rec, magnification, error_panel, (8.6, 5.0))
    drawing.update(k)
    if path is None:
        return drawing
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def check_animation_file(path: str | os.PathLike) -> str:
    """The animation format of ``path`` (".gif" or ".mp4"), checked before anything is
    computed.

    Parameters
    ----------
    path : path-like
        File an animation is to be written to.

    Raises
    ------
    ParameterError
        Another suffix.
    AnimationError
        An MP4 without ffmpeg on the PATH.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".mp4":
        if not animation.FFMpegWriter.isAvailable():
            raise AnimationError(f"cannot write {path}: MP4 needs ffmpeg on the PATH, "
                                 "which was not found; write a .gif instead")
    elif suffix != ".gif":
        raise ParameterError(f"animation file {path} must end in .gif or .mp4")
    return suffix


def _render_frames(fig, drawing: MechanismDrawing, idx: np.ndarray):
    """Yield RGB frames (h, w, 3): the static parts are drawn once, each frame only
    restores them and draws the moving artists (a full redraw per frame is 5x slower,
    mostly tick-label layout)."""
    moving = drawing.update(int(idx[0]))
    for a in moving:
        a.set_animated(True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    for k in idx:
        canvas.restore_region(background)
        # in zorder, as a full draw would stack them
        for a in sorted(drawing.update(int(k)), key=lambda a: a.get_zorder()):
            a.axes.draw_artist(a)
        yield np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _write_gif(path: Path, frames, fps: float) -> int:
    from PIL import Image

    images = []
    palette = None
    for rgb in frames:
        im = Image.fromarray(rgb)
        if palette is None:  # one palette for all frames: consistent colours, faster
            palette = im.quantize(colors=128, method=Image.Quantize.MEDIANCUT)
        images.append(im.quantize(palette=palette, dither=Image.Dither.NONE))
    images[0].save(path, save_all=True, append_images=images[1:], loop=0,
                   duration=int(round(1000 / fps)))
    return len(images)


def _write_mp4(path: Path, frames, fps: float) -> int:
    import subprocess

    first = next(frames)
    h, w, _ = first.shape
    cmd = [matplotlib.rcParams["animation.ffmpeg_path"], "-y", "-loglevel", "error",
           "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", f"{fps:g}",
           "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p",
           "-vcodec", "libx264", str(path)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    n = 0
    try:
        for rgb in (first, *frames):
            proc.stdin.write(rgb.tobytes())
            n += 1
    finally:
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace").strip()
        if proc.wait() != 0:
            raise AnimationError(f"ffmpeg failed writing {path}: {err.splitlines()[-1:]}")
    return n


def animate_run(run, path: str | os.PathLike, *, fps: float = DEFAULT_FPS,
                speed: float = 1.0, magnification: float | str = "auto",
                t_range: tuple[float, float] | None = None, dpi: int = 80,
                error_panel: bool = True, progress: bool = False) -> Path:
    """Animate a run to a GIF (Pillow) or MP4 (ffmpeg).

    Parameters
    ----------
    run : Run, run folder, SimulationResult or RunRecord
    path : path
        ``.gif`` or ``.mp4``.
    fps : float
        Frames per second of the file.
    speed : float
        Simulated seconds per second of the file (0.25: four times slower).
    magnification : float or "auto"
        Factor on the bending (see :mod:`.geometry`).
    t_range : (float, float), optional
        Part of the run to animate [s].
    dpi : int
        Resolution (80: 688 x 400 pixels).
    error_panel : bool
        |E - E_d| over time below the mechanism.
    progress : bool
        Print what is written and how long it took.

    Raises
    ------
    AnimationError
        MP4 without ffmpeg.
    """
    path = Path(path)
    suffix = check_animation_file(path)
    rec = _record(run)
    idx = frame_indices(rec.t, fps, speed, t_range)
    t_start = time.perf_counter()
    fig, drawing = _figure(rec, magnification, error_panel, (8.6, 5.0))
    fig.set_dpi(dpi)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        frames = _render_frames(fig, drawing, idx)
        n = (_write_gif if suffix == ".gif" else _write_mp4)(path, frames, fps)
    finally:
        plt.close(fig)
    if progress:
        print(f"animation {path}: {n} frames, {time.perf_counter() - t_start:.1f} s")
    return path

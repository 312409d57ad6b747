"""End-effector trajectories: rest-to-rest time law, paths, the paper's reference set.

A trajectory is a path r(sigma), sigma in [0, 1], traversed with the C3 rest-to-rest
law sigma(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7, tau = (t - t0) / T, with rest
phases before (t < t0) and after (t > t0 + T). Everything is analytic up to the third
time derivative and vectorised over time grids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

from .._checks import is_real, named_fields, plain_fields
from ..models import kinematics
from ..models.parameters import ManipulatorParameters
from ..exceptions import TrajectoryError

__all__ = ['REST_BEFORE', 'REST_AFTER', 'rest_to_rest', 'line_path', 'ellipse_path',
           'MIN_MOTION_STEPS', 'Trajectory', 'line', 'ellipse', 'REFERENCE_LINE',
           'REFERENCE_ELLIPSE', 'TRAJECTORY_NAMES', 'get_trajectory', 'check_workspace',
           'check_point']

#: default rest before the motion [s] (the motion starts at t0)
REST_BEFORE = 1.0
#: default rest after the motion [s]
REST_AFTER = 1.5

PathFn = Callable[[np.ndarray], "tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]"]



def rest_to_rest(tau: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """C3 rest-to-rest law and its first three derivatives with respect to tau."""
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    t2 = tau * tau
    t3 = t2 * tau
    s = t3 * tau * (35 - 84 * tau + 70 * t2 - 20 * t3)
    ds = t3 * (140 - 420 * tau + 420 * t2 - 140 * t3)
    dds = t2 * (420 - 1680 * tau + 2100 * t2 - 840 * t3)
    ddds = tau * (840 - 5040 * tau + 8400 * t2 - 4200 * t3)
    return s, ds, dds, ddds


def line_path(start: ArrayLike, end: ArrayLike) -> PathFn:
    """Straight path from ``start`` to ``end`` [m]."""
    a = np.asarray(start, dtype=float)
    b = np.asarray(end, dtype=float)

    def path(sig):
        sig = np.asarray(sig, dtype=float)[..., None]
        z = np.zeros_like(sig) * a
        return a + sig * (b - a), z + (b - a), z, z
    return path


def ellipse_path(center: ArrayLike, semi_x: float, semi_y: float,
                 phase0: float = np.pi, turns: float = 1.0) -> PathFn:
    """Ellipse, counter-clockwise from phase ``phase0`` [rad] through ``turns`` turns."""
    c = np.asarray(center, dtype=float)
    w = 2 * np.pi * turns

    def path(sig):
        ph = phase0 + w * np.asarray(sig, dtype=float)
        cp, sp = np.cos(ph), np.sin(ph)
        r = np.stack([semi_x * cp, semi_y * sp], axis=-1)
        d1 = np.stack([-semi_x * sp, semi_y * cp], axis=-1) * w
        return c + r, d1, -r * w**2, -d1 * w**2
    return path


#: fewest grid steps a motion must span (:meth:`Trajectory.time_grid`)
MIN_MOTION_STEPS = 10
#: finest grid spacing [s]: the controllers' shortest sample time (``RunSettings.step``);
#: a finer grid of a few seconds' path fills the memory to no purpose
MIN_DT = 1e-5


@named_fields
@dataclass(frozen=True)
class Trajectory:
    """A timed end-effector trajectory.

    Attributes
    ----------
    name : str
    path : callable
        ``path(sigma) -> (r, r', r'', r''')``, derivatives with respect to sigma, each of
        shape (..., 2) [m].
    T : float
        Motion duration [s].
    t0 : float
        Start of the motion [s]; the trajectory rests on [0, t0].
    rest_after : float
        Rest after the motion [s].
    kind : str
        ``"line"``, ``"ellipse"`` or ``"custom"`` (selects e.g. the camera frame rate).
    """

    name: str
    path: PathFn
    T: float
    t0: float = REST_BEFORE
    rest_after: float = REST_AFTER
    kind: str = "custom"

    def __post_init__(self) -> None:
        plain_fields(self)
        for field, value in (("T", self.T), ("t0", self.t0), ("rest_after", self.rest_after)):
            if not (is_real(value) and np.isfinite(value)):
                raise TrajectoryError(f"{field} = {value!r} s must be a finite number")
        if not self.T > 0:
            raise TrajectoryError(f"T = {self.T!r} s must be > 0")
        if self.t0 < 0 or self.rest_after < 0:
            raise TrajectoryError(f"rest phases t0 = {self.t0} s, rest_after = "
                                  f"{self.rest_after} s must be >= 0")
        r = np.asarray(self.path(np.linspace(0, 1, 11))[0])
        if r.shape != (11, 2) or not np.all(np.isfinite(r)):
            raise TrajectoryError(f"path of {self.name!r} must return finite (n, 2) "
                                  f"points, got shape {r.shape}")
        self._check_derivatives()
        ref = _REFERENCES.get(self.name)
        if ref is not None:
            # a run, a cache entry or a report names its trajectory: a reference name
            # on another path or timing would pass for the reference
            path, T, kind = ref
            same = (self.T, self.t0, self.rest_after, self.kind) == \
                (T, REST_BEFORE, REST_AFTER, kind) \
                and np.allclose(r, path(np.linspace(0, 1, 11))[0], rtol=0.0, atol=1e-12)
            if not same:
                raise TrajectoryError(f"name {self.name!r} is a reference trajectory's, "
                                      "and this path, timing or kind differs from it; "
                                      "give the trajectory another name")

    def _check_derivatives(self) -> None:
        """r', r'' and r''' against difference quotients of the next lower one at a few
        inner points: a path returning zeros for them ran without a word, at ten times
        the tracking error. Central or one-sided: a spline's r''' jumps at its knots."""
        sigma, h = np.array([0.13, 0.37, 0.61, 0.83]), 1e-4
        try:  # constants as (2,) arrays broadcast, as the trajectory uses them
            at, below, above = (
                tuple(np.broadcast_to(np.asarray(v, dtype=float), (sigma.size, 2))
                      for v in self.path(x)) for x in (sigma, sigma - h, sigma + h))
        except (TypeError, ValueError):
            at = ()
        if len(at) != 4 or not all(np.all(np.isfinite(v)) for v in at + below + above):
            raise TrajectoryError(f"path of {self.name!r} must return r, r', r'' and r''' "
                                  "as finite (n, 2) arrays")
        names = ("r", "r'", "r''", "r'''")
        for k in (1, 2, 3):
            quotients = ((above[k - 1] - below[k - 1]) / (2 * h),
                         (at[k - 1] - below[k - 1]) / h, (above[k - 1] - at[k - 1]) / h)
            # 1e-3 of the derivative's size for the central quotient (its error is h^2 / 6
            # of the next derivative, some 1e-8 on the reference paths), 1e-2 for the
            # one-sided ones (h / 2 of it)
            size = max(np.abs(quotients[0]).max(), np.abs(at[k]).max(), 1e-9)
            bad = np.ones(sigma.size, dtype=bool)
            for q, tol in zip(quotients, (1e-3, 1e-2, 1e-2)):
                bad &= np.abs(q - at[k]).max(axis=1) > tol * size
            if bad.any():
                i = int(np.argmax(bad))
                given, wanted = (f"({v[i, 0]:.4g}, {v[i, 1]:.4g}) m"
                                 for v in (at[k], quotients[0]))
                raise TrajectoryError(
                    f"path of {self.name!r}: {names[k]} at sigma = {sigma[i]:g} is "
                    f"{given}, the difference quotient of {names[k - 1]} {wanted}; "
                    "path(sigma) must return r and its first three derivatives with "
                    "respect to sigma")

    @property
    def window(self) -> tuple[float, float]:
        """Motion window [t0, t0 + T] [s]."""
        return self.t0, self.t0 + self.T

    @property
    def t_end(self) -> float:
        """End of the trajectory including the rest after the motion [s]."""
        return self.t0 + self.T + self.rest_after

    def time_grid(self, dt: float = 1e-3) -> np.ndarray:
        """Uniform grid from 0 to :attr:`t_end` [s].

        Parameters
        ----------
        dt : float
            Grid spacing [s]; the motion must span at least ``MIN_MOTION_STEPS`` of it
            (fewer samples would miss the acceleration phases, and the feedforward
            would jump between rests).
        """
        if not (is_real(dt) and MIN_DT <= dt < math.inf):
            raise TrajectoryError(f"dt = {dt!r} s is outside the allowed range "
                                  f"[{MIN_DT:g}, {self.T / MIN_MOTION_STEPS:g}] s for "
                                  f"{self.name!r}")
        if self.T < MIN_MOTION_STEPS * dt:
            raise TrajectoryError(
                f"motion duration T = {self.T:g} s of {self.name!r} spans fewer than "
                f"{MIN_MOTION_STEPS} grid steps of dt = {dt:g} s; allowed: T >= "
                f"{MIN_MOTION_STEPS * dt:g} s (or a smaller dt)")
        n = int(round(self.t_end / dt))
        return np.linspace(0.0, n * dt, n + 1)

    def sigma(self, t: ArrayLike) -> tuple[np.ndarray, ...]:
        """Path parameter and its time derivatives at ``t``.

        Parameters
        ----------
        t : array_like
            Times [s].
        """
        tau = (np.asarray(t, dtype=float) - self.t0) / self.T
        s, ds, dds, ddds = rest_to_rest(tau)  # derivatives vanish at both rests
        return s, ds / self.T, dds / self.T**2, ddds / self.T**3

    def evaluate(self, t: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """r, r', r'', r''' [m, m/s, m/s^2, m/s^3] at times ``t``, shape (..., 2).

        Parameters
        ----------
        t : array_like
            Times [s].
        """
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)):
            raise TrajectoryError("time samples contain NaN or inf")
        s, ds, dds, ddds = (x[..., None] for x in self.sigma(t))
        r, r1, r2, r3 = self.path(s[..., 0])
        return (r, r1 * ds, r2 * ds**2 + r1 * dds,
                r3 * ds**3 + 3 * r2 * ds * dds + r1 * ddds)

    def position(self, t: ArrayLike) -> np.ndarray:
        """Desired end-effector position at ``t`` [m], shape (..., 2).

        Parameters
        ----------
        t : array_like
            Times [s].
        """
        s = self.sigma(t)[0]
        return self.path(s)[0]


def line(start: ArrayLike, end: ArrayLike, T: float, name: str | None = None,
         **kw) -> Trajectory:
    """Rest-to-rest straight line.

    Parameters
    ----------
    start, end : array_like, shape (2,)
        End points [m].
    T : float
        Motion duration [s].
    name : str, optional
        Default ``line-<T>`` on the reference line, else with the end points, e.g.
        ``line-0.5-from--0.6_-0.5-to--0.7_-0.3`` (a feedforward is matched to its
        trajectory by name and path).
    **kw
        ``t0``, ``rest_after`` of :class:`Trajectory`.
    """
    if name is None:
        name = f"line-{T:g}"
        a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        if a.shape != (2,) or b.shape != (2,) \
                or not np.array_equal(np.stack([a, b]), np.asarray(REFERENCE_LINE)):
            name += f"-from-{_point(start)}-to-{_point(end)}"
        name += _timing(**kw)
    return Trajectory(name, line_path(start, end), T, kind="line", **kw)


def _point(p: ArrayLike) -> str:
    return "_".join(f"{float(c):g}" for c in np.ravel(p))


def _timing(t0: float = REST_BEFORE, rest_after: float = REST_AFTER) -> str:
    """The default name's suffix for rests other than the reference's."""
    return (f"-t0-{t0:g}" if t0 != REST_BEFORE else "") + \
        (f"-rest-{rest_after:g}" if rest_after != REST_AFTER else "")


def ellipse(center: ArrayLike, semi_x: float, semi_y: float, T: float,
            name: str | None = None, phase0: float = np.pi, **kw) -> Trajectory:
    """Rest-to-rest ellipse, one counter-clockwise turn from ``phase0``.

    Parameters
    ----------
    center : array_like, shape (2,)
        Centre [m].
    semi_x, semi_y : float
        Semi-axes along x and y [m].
    T : float
        Motion duration [s].
    name : str, optional
        Default ``ellipse-<T>`` on the reference ellipse, else with its centre,
        semi-axes and start phase, e.g. ``ellipse-2-at--0.65_-0.3-0.1x0.05-phase3.14159``.
    phase0 : float
        Start phase [rad] (pi: the left end of the x axis).
    **kw
        ``t0``, ``rest_after`` of :class:`Trajectory`.
    """
    if name is None:
        name = f"ellipse-{T:g}"
        c = np.asarray(center, dtype=float)
        ref_c, ref_x, ref_y = REFERENCE_ELLIPSE
        if c.shape != (2,) or not np.array_equal(c, ref_c) or \
                (semi_x, semi_y, phase0) != (ref_x, ref_y, np.pi):
            name += f"-at-{_point(center)}-{semi_x:g}x{semi_y:g}-phase{phase0:g}"
        name += _timing(**kw)
    return Trajectory(name, ellipse_path(center, semi_x, semi_y, phase0), T,
                      kind="ellipse", **kw)


REFERENCE_LINE = ((-0.6, -0.5), (-0.75, -0.25))
REFERENCE_ELLIPSE = ((-0.65, -0.30), 0.15, 0.10)

#: reference name -> (path, T, kind), which no other trajectory may carry (the kind
#: chooses the camera's frame rate)
_REFERENCES: dict[str, tuple[PathFn, float, str]] = {
    "line-0.5": (line_path(*REFERENCE_LINE), 0.5, "line"),
    "line-2": (line_path(*REFERENCE_LINE), 2.0, "line"),
    "ellipse-2": (ellipse_path(*REFERENCE_ELLIPSE, np.pi), 2.0, "ellipse"),
}

_NAMED: dict[str, Callable[[], Trajectory]] = {
    "line-0.5": lambda: line(*REFERENCE_LINE, 0.5, name="line-0.5"),
    "line-2": lambda: line(*REFERENCE_LINE, 2.0, name="line-2"),
    "ellipse-2": lambda: ellipse(*REFERENCE_ELLIPSE, 2.0, name="ellipse-2"),
}

TRAJECTORY_NAMES = tuple(_NAMED)


def get_trajectory(name: str) -> Trajectory:
    """One of the paper's reference trajectories by name.

    Parameters
    ----------
    name : str or Trajectory
        ``line-0.5``, ``line-2`` or ``ellipse-2``; a Trajectory is returned unchanged.

    Raises
    ------
    TrajectoryError
        For an unknown name (the message lists the known ones).
    """
    if isinstance(name, Trajectory):
        return name
    if name not in _NAMED:
        raise TrajectoryError(f"unknown trajectory {name!r}; known: {', '.join(_NAMED)}")
    return _NAMED[name]()


def check_workspace(params: ManipulatorParameters, traj: Trajectory, dt: float = 1e-3,
                    margin: float = 0.01) -> kinematics.Pose:
    """Check that the whole trajectory is feasible for the rigid mechanism.

    Every point must be reachable in the working assembly mode, both movers inside the
    stroke, and the mover distance d at least ``margin`` [m] away from the toggle
    d_rev and from the stretched pose a + b.

    Returns
    -------
    Pose
        The rigid inverse kinematics on the grid.

    Raises
    ------
    TrajectoryError
        Naming the time, the point and the violated limit.
    """
    t = traj.time_grid(dt)
    return _check_poses(params, traj.position(t), t, margin, f"trajectory {traj.name!r}")


def check_point(params: ManipulatorParameters, point, margin: float = 0.01
                ) -> kinematics.Pose:
    """Check that E at ``point`` is a feasible pose, as :func:`check_workspace` checks
    every point of a trajectory.

    Parameters
    ----------
    params : ManipulatorParameters
        The model.
    point : (float, float)
        End-effector position [m].
    margin : float
        Distance [m] the mover distance keeps from the toggle and the stretched pose.

    Raises
    ------
    TrajectoryError
        Naming the point and the violated limit.
    """
    E = np.asarray(point, dtype=float).reshape(1, 2)
    return _check_poses(params, E, None, margin, f"point {tuple(float(v) for v in E[0])}")


def _check_poses(params, E: np.ndarray, t: np.ndarray | None, margin: float,
                 subject: str) -> kinematics.Pose:
    """The checks of :func:`check_workspace` on the points ``E`` at times ``t`` (None:
    points without a time), errors prefixed by ``subject``."""
    try:
        pose = kinematics.inverse(params, E, t=t)
    except kinematics.KinematicsError as err:
        raise TrajectoryError(f"{subject}: {err}") from None
    d = kinematics.mover_distance(params, pose.s1 + pose.s2)
    d_rev = kinematics.toggle_distance(params)
    d_max = params.long_link.joint_position + params.short_link.length
    for bad, what in ((d < d_rev + margin, f"toggle d_rev = {d_rev:.4f} m"),
                      (d > d_max - margin, f"stretched pose d = {d_max:.4f} m")):
        if np.any(bad):
            k = int(np.argmax(bad))
            when = "" if t is None else f" at t = {t[k]:.4g} s"
            raise TrajectoryError(
                f"{subject}: E = ({E[k, 0]:.4g}, {E[k, 1]:.4g}) m{when} has mover "
                f"distance d = {d[k]:.4f} m within the margin {margin} m of the {what}")
    return pose

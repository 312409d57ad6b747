"""The feedforward record shared by the rigid and the elastic inversion."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable

import numpy as np

from ..storage import load_npz, save_npz_atomic

__all__ = ["Feedforward"]


@dataclass
class Feedforward:
    """Precomputed mover trajectories and inputs for one end-effector trajectory.

    Arrays are sampled on the time grid ``t``; rows are time samples.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Time [s].
    s, v, a : ndarray, shape (n, 2)
        Mover positions [m], velocities [m/s], accelerations [m/s^2].
    F : ndarray, shape (n, 2)
        Mover forces along s1, s2 [N].
    i : ndarray, shape (n, 2)
        Currents i = F / k_F [A].
    alpha : ndarray, shape (n, 2)
        Link angles alpha1, alpha2 [rad].
    E : ndarray, shape (n, 2)
        Desired end-effector position [m].
    model : str
        ``"rigid"`` or ``"elastic"``.
    trajectory : str
        Trajectory name.
    q_e, q_e_t : ndarray, shape (n, n_modes), optional
        Elastic coordinates and their rates (elastic feedforward).
    lam : ndarray, shape (n, k), optional
        Constraint forces of the loop (elastic feedforward) [N].
    kappa, kappa_t : ndarray, shape (n,), optional
        Gauge curvature [1/m] and its rate [1/(m s)].
    q_m : ndarray, shape (n,), optional
        First-mode coordinate used by the curvature controller.
    meta : dict
        Parameters, solver diagnostics, versions.
    """

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    a: np.ndarray
    F: np.ndarray
    i: np.ndarray
    alpha: np.ndarray
    E: np.ndarray
    model: str
    trajectory: str
    q_e: np.ndarray | None = None
    q_e_t: np.ndarray | None = None
    lam: np.ndarray | None = None
    kappa: np.ndarray | None = None
    kappa_t: np.ndarray | None = None
    q_m: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        # the dataclass's printed every array and the parameters
        t = self.t
        return (f"Feedforward(model={self.model!r}, trajectory={self.trajectory!r}, "
                f"{t.size} samples over [{t[0]:g}, {t[-1]:g}] s"
                + (f", dt = {t[1] - t[0]:g} s" if t.size > 1 else "") + "; "
                f"peak |s| {np.abs(self.s).max():.4g} m, |i| {np.abs(self.i).max():.4g} A)")

    def _arrays(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)
                if isinstance(getattr(self, f.name), np.ndarray)}

    def save(self, path: str | os.PathLike) -> Path:
        """Write an ``.npz`` atomically, ``meta`` included.

        Parameters
        ----------
        path : path
            File to write.
        """
        meta = dict(self.meta, model=self.model, trajectory=self.trajectory)
        return save_npz_atomic(path, self._arrays(), meta)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Feedforward":
        """Inverse of :meth:`save`.

        Parameters
        ----------
        path : path
            File written by :meth:`save`.
        """
        arrays, meta = load_npz(path)
        return cls(model=meta.pop("model"), trajectory=meta.pop("trajectory"), meta=meta,
                   **arrays)

    @property
    def bvp(self):
        """Diagnostics of the stable inversion (:class:`~lambda_exu.inversion.elastic.BVPReport`);
        None for a rigid feedforward."""
        if "bvp" not in self.meta:
            return None
        from .elastic import BVPReport

        return BVPReport(**self.meta["bvp"])

    def peaks(self) -> dict:
        """Largest |value| of positions, velocities, accelerations, forces, currents."""
        return {k: np.abs(getattr(self, k)).max(axis=0).tolist()
                for k in ("s", "v", "a", "F", "i")}

    def _interp(self, y: np.ndarray) -> Callable[[float], tuple[float, float]]:
        t = self.t

        def f(tt: float) -> tuple[float, float]:
            return float(np.interp(tt, t, y[:, 0])), float(np.interp(tt, t, y[:, 1]))
        return f

    def motion(self) -> Callable[[float], tuple[float, float]]:
        """``motion(t) -> (s1, s2)`` [m], linear between samples, held at the ends."""
        return self._interp(self.s)

    def velocity(self) -> Callable[[float], tuple[float, float]]:
        """``velocity(t) -> (v1, v2)`` [m/s], linear between samples."""
        return self._interp(self.v)

    def forces(self) -> Callable[[float], tuple[float, float]]:
        """``forces(t) -> (F1, F2)`` [N], linear between samples."""
        return self._interp(self.F)

    def plot(self, path: str | os.PathLike) -> Path:
        """Mover positions, velocities, forces and currents over time (PNG).

        Parameters
        ----------
        path : path
            PNG file to write.
        """
        from ..plotting import plot_feedforward

        return plot_feedforward(self, path)

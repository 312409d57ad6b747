"""Cache of feedforwards (the elastic one is an expensive BVP): in the process and on
disk, shared by sweeps, worker processes and repeated command-line runs.

Location: ``$LAMBDA_EXU_CACHE`` or ``~/.cache/lambda-exu``. An entry is keyed by the
model parameters, the trajectory, the inversion model, the grid, the package version and
a hash of the source code that computes it, written atomically, and verified when it is
loaded (the same key, model, trajectory, parameters and grid, finite arrays); an entry
that fails any check is recomputed. The cache is an optimisation only: a folder that
cannot be written is skipped with a warning, never a reason for a run to fail.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..exceptions import ParameterError
from .. import __version__
from ..models.parameters import ManipulatorParameters
from .elastic import elastic_feedforward
from .feedforward import Feedforward
from .rigid import rigid_feedforward
from .trajectories import Trajectory

__all__ = ["cached_feedforward", "cache_dir", "cache_key", "cache_path"]

_MODELS = ("elastic", "rigid")


def cache_dir() -> Path:
    """The cache folder: ``$LAMBDA_EXU_CACHE`` or ``~/.cache/lambda-exu``."""
    return Path(os.environ.get("LAMBDA_EXU_CACHE", Path.home() / ".cache" / "lambda-exu"))


@lru_cache(maxsize=1)
def _code_hash() -> str:
    """Hash of the modules a feedforward depends on (the model and the inversion)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for sub in ("models", "inversion"):
        for path in sorted((root / sub).glob("*.py")):
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_key(params: ManipulatorParameters, trajectory: str, model: str,
              dt: float) -> str:
    """Key of a cache entry: inputs, package version and code hash."""
    text = json.dumps([params.to_dict(), trajectory, model, float(dt), __version__,
                       _code_hash()], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def cache_path(params: ManipulatorParameters, trajectory: str, model: str = "elastic",
               dt: float | None = None) -> Path:
    """The disk cache's file of a named trajectory's feedforward (it exists once
    :func:`cached_feedforward` has computed it with this code version)."""
    dt = params.drive.sample_time if dt is None else float(dt)
    return cache_dir() / f"ff-{trajectory}-{model}-{cache_key(params, trajectory, model, dt)}.npz"


@lru_cache(maxsize=32)
def _computed(params: ManipulatorParameters, trajectory: str, model: str,
              dt: float) -> Feedforward:
    path = cache_path(params, trajectory, model, dt)
    ff = _load_verified(path, params, trajectory, model, dt)
    if ff is not None:
        return ff
    ff = _invert(params, trajectory, model, dt)
    ff.meta["cache_key"] = cache_key(params, trajectory, model, dt)
    try:
        ff.save(path)
    except OSError as err:  # read-only or full disk: the cache is only an optimisation
        warnings.warn(f"feedforward cache not written ({err}); set LAMBDA_EXU_CACHE to "
                      "a writable folder to keep feedforwards between runs",
                      RuntimeWarning, stacklevel=3)
    return ff


def _invert(params: ManipulatorParameters, trajectory: str | Trajectory, model: str,
            dt: float) -> Feedforward:
    invert = elastic_feedforward if model == "elastic" else rigid_feedforward
    return invert(params, trajectory, dt=dt)


def cached_feedforward(params: ManipulatorParameters, trajectory: str | Trajectory,
                       model: str = "elastic", dt: float | None = None) -> Feedforward:
    """Feedforward of a named trajectory: from memory, from the disk cache, or computed.

    Parameters
    ----------
    params : ManipulatorParameters
        The model the feedforward is computed on.
    trajectory : str or Trajectory
        Name of a reference trajectory (``line-0.5``, ``line-2``, ``ellipse-2``); a
        :class:`~lambda_exu.inversion.trajectories.Trajectory` of your own is computed
        each time (the cache is keyed by name).
    model : {"elastic", "rigid"}
        Stable inversion of the flexible model, or the rigid inverse dynamics.
    dt : float, optional
        Grid spacing [s]; default ``params.drive.sample_time``.

    Returns
    -------
    Feedforward
        Shared between callers of the same process: do not modify it.
    """
    if model not in _MODELS:
        raise ParameterError(f"model = {model!r}; allowed: 'elastic', 'rigid'")
    dt = params.drive.sample_time if dt is None else float(dt)
    if isinstance(trajectory, Trajectory):
        return _invert(params, trajectory, model, dt)
    return _computed(params, trajectory, model, dt)


def _load_verified(path: Path, params: ManipulatorParameters, trajectory: str,
                   model: str, dt: float) -> Feedforward | None:
    """The entry at ``path`` if it is what its name says, else None."""
    if not path.exists():
        return None
    try:
        ff = Feedforward.load(path)
    except Exception:  # a partial or foreign file: recompute
        return None
    ok = (ff.meta.get("cache_key") == cache_key(params, trajectory, model, dt)
          and ff.model == model and ff.trajectory == trajectory
          and _same_params(ff.meta.get("params"), params)
          and ff.t.size > 1 and abs(float(ff.t[1] - ff.t[0]) - dt) < 1e-9 * dt
          and all(np.all(np.isfinite(a)) for a in ff._arrays().values()))
    return ff if ok else None


def _same_params(record, params: ManipulatorParameters) -> bool:
    try:
        return not ManipulatorParameters.from_dict(record).difference(params)
    except (ValueError, TypeError, AttributeError):
        return False

"""On-disk cache of feedforwards (the elastic one is an expensive BVP), shared by
sweeps, worker processes and repeated CLI runs.

Location: ``$LAMBDA_EXU_CACHE`` or ``~/.cache/lambda-exu``. Entries are keyed by the
parameters, trajectory, model, grid and package version, written atomically; an entry
that does not load is recomputed.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from .. import __version__
from ..controllers.closed_loop import cached_feedforward
from ..inversion.feedforward import Feedforward
from ..models.parameters import ManipulatorParameters


def cache_dir() -> Path:
    return Path(os.environ.get("LAMBDA_EXU_CACHE", Path.home() / ".cache" / "lambda-exu"))


def feedforward(params: ManipulatorParameters, trajectory: str, model: str,
                dt: float | None = None) -> Feedforward:
    """Feedforward of a named trajectory from the disk cache, computed when missing."""
    dt = params.drive.sample_time if dt is None else dt
    key = hashlib.sha256(json.dumps([params.to_dict(), trajectory, model, dt, __version__],
                                    sort_keys=True).encode()).hexdigest()[:20]
    path = cache_dir() / f"ff-{trajectory}-{model}-{key}.npz"
    if path.exists():
        try:
            return Feedforward.load(path)
        except Exception:  # a partial or foreign file: recompute below
            pass
    ff = cached_feedforward(params, trajectory, model, dt)
    ff.save(path)
    return ff

"""Atomic result files: arrays plus a JSON ``meta`` record in one ``.npz``."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

__all__ = ['save_npz_atomic', 'load_npz', 'write_text_atomic', 'write_csv_atomic',
           'versions']


def save_npz_atomic(path: str | os.PathLike, arrays: dict, meta: dict) -> Path:
    """Write ``arrays`` and ``meta`` (JSON) to ``path`` via a temporary file and a
    rename, so a killed process never leaves a partial file under the final name."""
    import numpy as np

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # unique per process and thread, created with the umask's mode as the JSON and
    # CSV files are (mkstemp's would be 0600)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}-{threading.get_ident()}")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_npz(path: str | os.PathLike) -> tuple[dict, dict]:
    """Inverse of :func:`save_npz_atomic`: (arrays, meta).

    Raises
    ------
    ParameterError
        A file that is not a complete .npz archive of arrays with a JSON ``meta``
        (empty, cut short, another format, pickled objects), naming the file.
    OSError
        A file that cannot be read (missing, no permission).
    """
    import zipfile

    import numpy as np

    from .exceptions import ParameterError

    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files if k != "meta"}
            meta = json.loads(str(data["meta"])) if "meta" in data.files else {}
    except (EOFError, zipfile.BadZipFile, ValueError) as err:
        # ValueError: pickled objects (refused), a bad array header or bad JSON
        why = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ParameterError(f"{path} is not a lambda-exu .npz file ({why})") from None
    return arrays, meta


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write text via a temporary file (unique per process) and a rename, so a killed
    process never leaves a partial file under the final name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + f".tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def write_csv_atomic(path: str | os.PathLike, rows: list[dict]) -> Path:
    """Write dict rows (columns from their union, in order of appearance) atomically."""
    import csv
    import io

    cols: list[str] = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    w.writerows(rows)
    return write_text_atomic(path, buf.getvalue())


def versions() -> dict:
    """Package versions recorded beside results."""
    import exudyn
    import numpy
    import scipy

    from . import __version__
    from ._jit import COMPILED, numba

    return {"lambda-exu": __version__, "exudyn": exudyn.__version__,
            "numpy": numpy.__version__, "scipy": scipy.__version__,
            # the EE kernels compiled or in Python: the same numbers to round-off
            "numba": numba.__version__ if COMPILED else None}

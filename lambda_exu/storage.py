"""Atomic result files: arrays plus a JSON ``meta`` record in one ``.npz``, and
strict JSON for every record the toolkit writes."""

from __future__ import annotations

import json
import math
import os
import threading
from pathlib import Path

__all__ = ['save_npz_atomic', 'load_npz', 'write_text_atomic', 'write_csv_atomic',
           'versions', 'to_json', 'from_json']

#: what :func:`to_json` writes for the floats JSON has no literal for
_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _strict(obj):
    if isinstance(obj, float) and not math.isfinite(obj):  # numpy's float64 as well
        return "nan" if obj != obj else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, str) and obj in _NON_FINITE:
        from .exceptions import ParameterError

        raise ParameterError(f"the string {obj!r} in a record would be read back as a "
                             "float; allowed: any other string (e.g. a trajectory name)")
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    return obj


def _numbers(obj):
    if isinstance(obj, str):
        return _NON_FINITE.get(obj, obj)
    if isinstance(obj, dict):
        return {k: _numbers(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_numbers(v) for v in obj]
    return obj


def to_json(obj, **kwargs) -> str:
    """Strict JSON text (RFC 8259) of ``obj``: a float that is not finite is written
    as the string ``"inf"``, ``"-inf"`` or ``"nan"``, since Python's own ``Infinity``
    and ``NaN`` are not JSON and jq, JavaScript and most other readers refuse them.

    Parameters
    ----------
    obj
        Dicts, lists, tuples, strings, numbers, booleans and None.
    **kwargs
        Passed to :func:`json.dumps` (``indent``, ``sort_keys``, ``default``, ...),
        except ``allow_nan``: the text is always strict.

    Raises
    ------
    ParameterError
        A string value ``"inf"``, ``"-inf"`` or ``"nan"``, which :func:`from_json`
        would read back as a float.
    TypeError
        ``allow_nan`` given.
    """
    if "allow_nan" in kwargs:
        raise TypeError("to_json writes strict JSON (a value that is not finite as a "
                        "string): allow_nan is not an option")
    return json.dumps(_strict(obj), allow_nan=False, **kwargs)


def from_json(text: str):
    """Inverse of :func:`to_json`: the strings ``"inf"``, ``"-inf"`` and ``"nan"``
    are read as floats (:func:`to_json` refuses them as strings);
    the ``Infinity`` and ``NaN`` of files written before 0.8.1 are read as well.

    Raises
    ------
    json.JSONDecodeError
        Text that is not JSON.
    """
    return _numbers(json.loads(text))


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
            np.savez(f, meta=np.array(to_json(meta)), **arrays)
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
            meta = from_json(str(data["meta"])) if "meta" in data.files else {}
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

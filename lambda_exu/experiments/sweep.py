"""Parameter sweeps: a spec (TOML or dict) names a grid over simulation settings and
physical parameters; every case runs through the pure :func:`run_case`.

Spec::

    [sweep]
    out = "results/sweeps/load_and_gain"   # one JSON per case + results.csv
    backend = "processes"                  # serial | processes | dask
    workers = 2
    scheduler = ""                         # dask scheduler address; "" = LocalCluster

    [base]                                 # settings shared by all cases
    case = 1
    trajectory = "line-0.5"
    curvature = "p"

    [grid]                                 # cartesian product of these lists
    load = [0.0, 0.2, 0.4, 0.6]
    Pcc = [0.0, 1.0, 2.0]
    "params.end_effector.mass" = [0.25, 0.3]   # any physical parameter, dotted
    "plant.friction.coulomb" = [10.0, 12.0]   # the simulated plant only (model unchanged)

``params.<group>.<field>`` changes the model (what the feedforward and the controllers
are designed on) and with it the plant; ``plant.<group>.<field>`` changes only the plant
Exudyn simulates, on top of the model. A relative ``out`` resolves against the spec
file's folder (against the working directory for a dict or TOML text).

A case's file is named by the hash of its settings and written atomically, so a killed
sweep resumes where it stopped; a file that does not parse or does not match its hash is
recomputed. A failing case, and a case whose worker process dies (killed, out of
memory), is recorded with its error and the others go on on a fresh worker; a rerun
counts recorded failures as finished unless asked to retry them. Ctrl-C stops the
workers at once, keeps every finished case and raises :class:`SweepInterrupted`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import logging
import os
import signal
import sys
import threading
import tomllib
import traceback
import warnings
from collections import deque
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from .._checks import is_int, is_real, plain, plain_scalar
from ..controllers.cases import ControlCase
from ..controllers.closed_loop import MODEL_ONLY_FIELDS
from ..controllers.ee_feedback import EEFeedbackDesign
from ..controllers.settings import RunSettings, check_setting, setting_fields
from ..estimation.filter import EstimatorSettings
from ..inversion.trajectories import Trajectory
from ..models.parameters import ManipulatorParameters
from ..exceptions import SweepInterrupted, SweepSpecError
from ..storage import from_json, to_json, versions, write_csv_atomic, write_text_atomic

#: sweep keys besides the physical parameters: the fields of RunSettings, the one
#: declaration of a run's settings (their types, choices, ranges and defaults)
SETTINGS = tuple(f.name for f in setting_fields())
CHOICES = {f.name: f.metadata["choices"] for f in setting_fields() if f.metadata["choices"]}
DEFAULTS = RunSettings().to_dict()
BACKENDS = ("serial", "processes", "dask")
#: how long a Dask scheduler address is tried before the sweep gives up [s]
SCHEDULER_TIMEOUT = 10
#: prefixes of physical-parameter keys: the model (and plant), or the plant alone
PARAM_PREFIXES = ("params", "plant")
#: prefixes of the end-effector loop's keys, 'ee_design.<field>' and
#: 'estimator.<field>': the keyword arguments of run_closed_loop they build
DESIGN_PREFIXES = {"ee_design": EEFeedbackDesign, "estimator": EstimatorSettings}

__all__ = ["BACKENDS", "CHOICES", "DEFAULTS", "SETTINGS", "SweepInterrupted",
           "SweepSpec", "SweepSpecError", "SweepSummary", "canonical", "case_key",
           "check_key",
           "case_designs", "case_params", "case_plant", "design_field", "parse_spec",
           "read_spec",
           "run_case", "run_sweep",
           "write_table"]


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep."""

    cases: tuple[dict, ...]
    out: Path
    backend: str = "serial"
    workers: int = 2
    scheduler: str = ""


def _param_field(name: str) -> tuple[str, str]:
    parts = name.split(".")
    groups = {f.name: f for f in dataclasses.fields(ManipulatorParameters)}
    if len(parts) != 3 or parts[0] not in PARAM_PREFIXES or parts[1] not in groups:
        raise SweepSpecError(f"unknown parameter {name!r}; physical parameters are "
                             f"'params.<group>.<field>' or 'plant.<group>.<field>' with "
                             f"group in {sorted(groups)}")
    fields = {f.name for f in dataclasses.fields(groups[parts[1]].default_factory)}
    if parts[2] not in fields:
        raise SweepSpecError(f"unknown parameter {name!r}; fields of {parts[1]!r}: "
                             f"{sorted(fields)}")
    return parts[1], parts[2]


def design_field(name: str) -> tuple[str, dataclasses.Field]:
    """The loop design and field of an end-effector loop's key.

    Parameters
    ----------
    name : str
        ``'ee_design.<field>'`` or ``'estimator.<field>'``.

    Returns
    -------
    (str, dataclasses.Field)
        The prefix and the field of :class:`EEFeedbackDesign` or
        :class:`EstimatorSettings`.

    Raises
    ------
    SweepSpecError
        An unknown field, naming the fields of that design.
    """
    parts = name.split(".")
    if len(parts) != 2:
        raise SweepSpecError(f"unknown parameter {name!r}; the end-effector loop's are "
                             f"'ee_design.<field>' or 'estimator.<field>'")
    fields = {f.name: f for f in dataclasses.fields(DESIGN_PREFIXES[parts[0]])}
    if parts[1] not in fields:
        raise SweepSpecError(f"unknown parameter {name!r}; fields of {parts[0]!r}: "
                             f"{sorted(fields)}")
    return parts[0], fields[parts[1]]


def _is_param_key(name: str) -> bool:
    """A physical parameter's key, 'params.<group>.<field>' or 'plant.<group>.<field>'."""
    return "." in name and name.split(".")[0] in PARAM_PREFIXES


def _is_design_key(name: str) -> bool:
    """A loop design's key, 'ee_design.<field>' or 'estimator.<field>'."""
    return "." in name and name.split(".")[0] in DESIGN_PREFIXES


def _is_setting(name: str) -> bool:
    """A RunSettings key, not a physical parameter or a loop design's field."""
    return not (_is_param_key(name) or _is_design_key(name))


def check_key(name: str, value: Any) -> None:
    """Check one sweep key and its value on their own: a :class:`RunSettings` field
    (its type and range), a physical parameter ``'params.<group>.<field>'`` or
    ``'plant.<group>.<field>'`` (a known field, a number) or an end-effector loop's
    ``'ee_design.<field>'`` or ``'estimator.<field>'`` (a known field, a number or a
    boolean).

    What holds only together with a case's other keys (fields of one object checked
    against each other, settings that do not apply to each other, what a run refuses
    up front) :func:`parse_spec` checks per case.

    Parameters
    ----------
    name : str
        The key as in a spec's ``[base]``, ``[grid]`` or ``[[list]]``.
    value : Any
        Its value as TOML gives it.

    Raises
    ------
    SweepSpecError
        Naming the key and, for an unknown one, the allowed keys.
    """
    value = plain_scalar(value)  # numpy scalars as TOML's values; a list as written
    if _is_design_key(name):
        # the range with the case's other fields of the same object (some are checked
        # together, release_band >= hold_band): _check_case builds them whole
        design_field(name)
        if not (is_real(value) or isinstance(value, bool)):
            raise SweepSpecError(f"{name} = {value!r} must be a number or a boolean")
        return
    if _is_param_key(name):
        field = ".".join(_param_field(name))
        if name.startswith("plant.") and field in MODEL_ONLY_FIELDS:
            # refused whatever its value: the model's value passed the run's own
            # check and ran silently without the plant change it seemed to ask for
            raise SweepSpecError(f"{name}: a run takes {field} from the model, not the "
                                 f"plant ({MODEL_ONLY_FIELDS[field]}); allowed: the "
                                 "other plant.<group>.<field>")
        if not is_real(value):
            raise SweepSpecError(f"{name} = {value!r} must be a number")
        return
    if name in ("case", "trajectory") and isinstance(value, (ControlCase, Trajectory)):
        # a case is keyed by its settings as a spec writes them (json.dumps raised a
        # TypeError for a Trajectory or ControlCase object)
        kind = type(value).__name__
        raise SweepSpecError(f"{name} = {kind}(...): a sweep takes a Table 1 case number "
                             f"and a trajectory's name, as a spec writes them; a {kind} of "
                             "your own runs with run_closed_loop (in a loop of your own)")
    if name not in SETTINGS:
        raise SweepSpecError(f"unknown parameter {name!r}; allowed: {sorted(SETTINGS)} "
                             "or 'params.<group>.<field>', 'plant.<group>.<field>', "
                             "'ee_design.<field>', 'estimator.<field>'")
    try:
        check_setting(name, value)
    except ValueError as err:
        raise SweepSpecError(str(err)) from None


def _check_case(i: int, n: int, case: dict, checked: set) -> None:
    """A whole case together, before any computing: settings that do not apply to each
    other, parameter values out of range, what a run refuses up front
    (:func:`~lambda_exu.controllers.closed_loop.check_run`, once per distinct
    parameters, trajectory, end time and measurement in ``checked``)."""
    from ..controllers.closed_loop import check_loop_designs, check_run

    try:
        st = RunSettings.from_dict({k: v for k, v in case.items() if _is_setting(k)})
        designs = case_designs(case)
        # only the estimator's refresh counts depend on it; the model only then
        h = st.sample_time(case_params(case)) if "estimator" in designs else None
        check_loop_designs(st, **designs, h=h,
                           names={p: f"'{p}.<field>'" for p in DESIGN_PREFIXES})
        key = (tuple(sorted((k, v) for k, v in case.items()
                            if _is_param_key(k))),
               str(st.trajectory), st.t_end, st.measure)
        if key not in checked:
            params = case_params(case)
            check_run(st, params, _with_overrides(params, case, "plant"))
            checked.add(key)
    except ValueError as err:
        # counted from 1, "of n": not a Table 1 case
        raise SweepSpecError(f"sweep case {i + 1} of {n} {case}: {err}") from None


def read_spec(spec: dict | str | os.PathLike, what: str = "sweep spec"
              ) -> tuple[dict, Path]:
    """A spec as a dict and the folder its relative paths resolve against.

    Parameters
    ----------
    spec : dict, str or path-like
        A dict, TOML text (a string with a newline or ``=``) or the path of a TOML file.
    what : str
        Name of the spec in error messages.

    Raises
    ------
    TypeError
        For a spec of another type.
    SweepSpecError
        A file that does not exist or cannot be read, or text that is not TOML.
    """
    if isinstance(spec, dict):
        return _as_toml(spec), Path.cwd()
    if not isinstance(spec, (str, os.PathLike)):
        raise TypeError(f"{what} must be a dict, TOML text or a file path, not "
                        f"{type(spec).__name__}")
    text = str(spec)
    is_text = not isinstance(spec, os.PathLike) and ("\n" in text or "=" in text)
    root = Path.cwd()
    if not is_text:
        path = Path(spec)
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise SweepSpecError(f"{what} file {str(path)!r} does not exist") from None
        except (OSError, UnicodeDecodeError) as err:
            raise SweepSpecError(f"{what} file {str(path)!r} cannot be read: "
                                 f"{err.strerror if isinstance(err, OSError) else err}"
                                 ) from None
        root = path.resolve().parent
    try:
        return tomllib.loads(text), root
    except tomllib.TOMLDecodeError as err:
        where = "" if is_text else f" {str(spec)!r}"
        raise SweepSpecError(f"{what}{where} is not valid TOML: {err}") from None


def _as_toml(value: Any) -> Any:
    """A spec built in Python as TOML would give it: numpy scalars as Python numbers,
    arrays and tuples as lists (a grid from ``np.linspace`` is a grid), recursively;
    the sweep's keys hash the values as JSON, which has no numpy types."""
    if isinstance(value, dict):
        return {k: _as_toml(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)) or isinstance(value, np.ndarray) and value.ndim:
        return [_as_toml(v) for v in value]
    return plain(value)  # a 0-d array as its scalar too


def parse_spec(spec: dict | str | os.PathLike) -> SweepSpec:
    """Validate a spec (dict, TOML text or TOML file) and expand its grid.

    Parameters
    ----------
    spec : dict, str or path-like
        A dict, TOML text (a string with a newline or ``=``) or a TOML file's path.

    A relative ``sweep.out`` resolves against the spec file's folder, so a spec works
    from any working directory (a dict or TOML text: against the working directory).

    Raises
    ------
    SweepSpecError
        Naming the offending entry: missing file, invalid TOML, unknown parameter, empty
        grid or list, wrong type, unknown backend.
    """
    spec, root = read_spec(spec)
    unknown = set(spec) - {"sweep", "base", "grid", "list"}
    if unknown:
        raise SweepSpecError(f"unknown section(s) {sorted(unknown)}; allowed: sweep, "
                             "base, grid, list")
    meta = dict(spec.get("sweep", {}))
    backend = meta.pop("backend", "serial")
    if backend not in BACKENDS:
        raise SweepSpecError(f"sweep.backend = {backend!r}; allowed: {list(BACKENDS)}")
    workers = meta.pop("workers", 2)
    if not is_int(workers) or workers < 1:
        raise SweepSpecError(f"sweep.workers = {workers!r} must be an integer >= 1")
    out = meta.pop("out", "results/sweep")
    if not isinstance(out, str) or not out:
        raise SweepSpecError(f"sweep.out = {out!r} must be a folder name (a string)")
    out = Path(os.path.normpath(root / out))
    scheduler = str(meta.pop("scheduler", ""))
    if meta:
        raise SweepSpecError(f"unknown sweep option(s) {sorted(meta)}; allowed: out, "
                             "backend, workers, scheduler")
    base = dict(spec.get("base", {}))
    for k, v in base.items():
        _check_in(k, v, "[base]")
    grid = spec.get("grid", {})
    lists = spec.get("list", [])
    if not grid and not lists:
        raise SweepSpecError("the spec has neither a [grid] nor [[list]] entries")
    cases = []
    if grid:
        for k, vals in grid.items():
            if not isinstance(vals, list) or not vals:
                raise SweepSpecError(f"grid entry {k!r} must be a non-empty list, got "
                                     f"{vals!r}")
            for v in vals:
                _check_in(k, v, "[grid]")
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            cases.append({**base, **dict(zip(keys, combo))})
    for i, entry in enumerate(lists, 1):  # counted as read: the first [[list]] is 1
        if not isinstance(entry, dict) or not entry:
            raise SweepSpecError(f"[[list]] entry {i} must be a non-empty table")
        for k, v in entry.items():
            _check_in(k, v, f"[[list]] entry {i}")
        cases.append({**base, **entry})
    checked: set = set()
    seen: dict[str, int] = {}
    for i, case in enumerate(cases):
        _check_case(i, len(cases), case, checked)
        # the same run twice (load = 0 and 0.0, or a default written out) would be
        # filed once and listed twice
        first = seen.setdefault(case_key(case), i)
        if first != i:
            raise SweepSpecError(f"sweep cases {first + 1} and {i + 1} of {len(cases)} "
                                 f"are the same run once the defaults are filled in "
                                 f"({cases[first]} and {case}); remove one")
    return SweepSpec(tuple(cases), out, backend, workers, scheduler)


def _check_in(name: str, value: Any, where: str) -> None:
    """:func:`check_key`, its message naming the spec's section."""
    try:
        check_key(name, value)
    except SweepSpecError as err:
        raise SweepSpecError(f"{where}: {err}") from None


#: the reference set, whose values give each parameter's type (built once: a set's
#: construction checks its geometry, 0.1-0.3 ms)
_REFERENCE = ManipulatorParameters()
_FLOAT_SETTINGS = {f.name for f in setting_fields() if "float" in str(f.type)}
_INT_SETTINGS = {f.name for f in setting_fields() if str(f.type).startswith("int")}


def canonical(settings: dict) -> dict:
    """A case's sweep keys with each number in its field's type: ``load = 0`` is
    ``load = 0.0`` and ``case = 1.0`` is ``case = 1`` (one case, one key).

    Parameters
    ----------
    settings : dict
        Sweep keys of one case.
    """
    out = {}
    for k, v in settings.items():
        v = plain_scalar(v)  # a float32 keys as its decimal, as in parse_spec
        if not is_real(v):
            out[k] = v
        elif _is_param_key(k):
            group, name = _param_field(k)
            default = getattr(getattr(_REFERENCE, group), name)
            out[k] = float(v) if isinstance(default, float) else v
        elif _is_design_key(k):
            kind = str(design_field(k)[1].type)
            out[k] = float(v) if "float" in kind else v
        elif k in _FLOAT_SETTINGS:
            out[k] = float(v)
        elif k in _INT_SETTINGS and float(v).is_integer():
            out[k] = int(v)
        else:
            out[k] = v
    return out


def case_key(settings: dict) -> str:
    """Stable hash of a case's settings (defaults filled in, numbers in their fields'
    types: :func:`canonical`; a loop design's field at its default is left out, as if
    not given).

    Parameters
    ----------
    settings : dict
        Sweep keys of one case.
    """
    full = {**DEFAULTS, **canonical(settings)}
    for k in [k for k in full if _is_design_key(k)]:
        if full[k] == design_field(k)[1].default:
            del full[k]
    return _hash(full)


def _hash(full: dict) -> str:
    # json.dumps, not to_json: the keys of results written before stay what they were
    return hashlib.sha256(json.dumps(full, sort_keys=True).encode()).hexdigest()[:16]


def _finished(cases_dir: Path, settings: dict, key: str) -> dict | None:
    """The case's finished result; one filed under the key its settings had before
    keys took numbers in their fields' types (0.6.1: ``load = 0`` apart from ``0.0``)
    is moved to its key now."""
    path = cases_dir / f"{key}.json"
    rec = _load_result(path, key)
    old = _hash({**DEFAULTS, **settings})
    if rec is not None or old == key:
        return rec
    rec = _load_result(cases_dir / f"{old}.json", old)
    if rec is not None:
        rec["key"] = key
        write_text_atomic(path, to_json(rec, indent=1))
        (cases_dir / f"{old}.json").unlink(missing_ok=True)
    return rec


def _with_overrides(params: ManipulatorParameters, settings: dict,
                    prefix: str) -> ManipulatorParameters:
    over: dict[str, dict] = {}
    for k, v in settings.items():
        if k.startswith(prefix + "."):
            group, name = _param_field(k)
            over.setdefault(group, {})[name] = v
    if not over:
        return params
    base = params.to_dict()
    for group, vals in over.items():
        base[group].update(vals)
    return ManipulatorParameters.from_dict(base)


def case_designs(settings: dict) -> dict:
    """The case's end-effector loop settings as keyword arguments of
    :func:`~lambda_exu.controllers.closed_loop.run_closed_loop`: ``ee_design`` and
    ``estimator`` from its 'ee_design.<field>' and 'estimator.<field>' values, the
    defaults for the others (only those given; none without such keys).

    Parameters
    ----------
    settings : dict
        Sweep keys of one case.
    """
    fields: dict[str, dict] = {}
    for k, v in settings.items():
        if _is_design_key(k):
            prefix, f = design_field(k)
            fields.setdefault(prefix, {})[f.name] = v
    return {prefix: DESIGN_PREFIXES[prefix](**vals) for prefix, vals in fields.items()}


def case_params(settings: dict) -> ManipulatorParameters:
    """The case's model: reference parameters with its 'params.<group>.<field>' values.

    Parameters
    ----------
    settings : dict
        Sweep keys of one case.
    """
    return _with_overrides(ManipulatorParameters(), settings, "params")


def case_plant(settings: dict) -> ManipulatorParameters:
    """The case's plant: its model with the 'plant.<group>.<field>' values on top.

    Parameters
    ----------
    settings : dict
        Sweep keys of one case.
    """
    return _with_overrides(case_params(settings), settings, "plant")


def run_case(settings: dict) -> dict:
    """One case of a sweep: pure (settings in, metrics out), picklable, no global state.

    The feedforward comes from the model (``params.*``) through the feedforward
    cache, so it is computed once per model however many plants (``plant.*``) run it.

    Parameters
    ----------
    settings : dict
        Sweep keys (:data:`SETTINGS`, ``params.*``, ``plant.*``, ``estimator.*``,
        ``ee_design.*``); missing ones take the defaults of
        :class:`~lambda_exu.controllers.settings.RunSettings`,
        :class:`~lambda_exu.estimation.filter.EstimatorSettings` and
        :class:`~lambda_exu.controllers.ee_feedback.EEFeedbackDesign`.

    Returns
    -------
    dict
        The flattened scalar metrics of the run
        (:meth:`~lambda_exu.controllers.closed_loop.RunMetrics.flat`, SI units).
    """
    from ..controllers.cases import get_case
    from ..controllers.closed_loop import run_closed_loop
    from ..controllers.settings import RunSettings
    from ..inversion.cache import cached_feedforward

    params = case_params(settings)
    plant = _with_overrides(params, settings, "plant")
    st = RunSettings.from_dict({k: v for k, v in settings.items() if _is_setting(k)})
    ff = cached_feedforward(params, st.trajectory, get_case(st.case).feedforward, st.step)
    run = run_closed_loop(st, params=params, plant=plant, feedforward=ff,
                          **case_designs(settings))
    out = run.metrics.flat()
    return out


def _load_result(path: Path, key: str) -> dict | None:
    """A finished result, or None when missing, partial, corrupt or of another case."""
    try:
        rec = from_json(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(rec, dict) or rec.get("key") != key or rec.get("status") not in (
            "done", "failed"):
        return None
    return rec


def _execute(settings: dict, runner: Callable[[dict], dict] = run_case) -> dict:
    from threadpoolctl import threadpool_limits

    try:
        # one BLAS thread in every backend: the thread count changes the round-off of
        # the FE invariants (1e-16), which stick-slip friction amplifies to 1e-8
        with threadpool_limits(limits=1):
            return {"status": "done", "metrics": runner(settings)}
    except Exception as err:  # a failing case is recorded, the sweep goes on
        return {"status": "failed", "error": f"{type(err).__name__}: {err}",
                "traceback": traceback.format_exc(limit=5)}


def _died(exitcode: int | None) -> dict:
    if exitcode is not None and exitcode < 0:
        try:
            how = f"killed by signal {signal.Signals(-exitcode).name}"
        except ValueError:
            how = f"killed by signal {-exitcode}"
    else:
        how = f"exit code {exitcode}"
    return {"status": "failed",
            "error": f"WorkerDied: the worker process running this case died ({how})"}


def _worker_loop(conn, runner: Callable[[dict], dict]) -> None:
    # Ctrl-C goes to the whole process group; the parent alone handles it (and stops
    # the workers), so a worker never prints a half-finished solver's messages
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        item = conn.recv()
        if item is None:
            return
        conn.send(_execute(item, runner))


class _Worker:
    """One local worker process fed one case at a time over a pipe, so that a worker
    that dies takes exactly its own case with it."""

    def __init__(self, ctx, runner):
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_loop, args=(child, runner), daemon=True)
        self.process.start()
        child.close()
        self.task = None
        self.group: str | None = None

    def stop(self, force: bool = False) -> None:
        if force:
            self.process.kill()
        else:
            try:
                self.conn.send(None)
            except OSError:
                pass
        self.process.join(timeout=5)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.conn.close()


def _physical_group(settings: dict) -> str:
    """Cases with the same physical parameters share a worker: its caches (reduced
    link, damping, design tables) are per parameter set."""
    return json.dumps({k: v for k, v in settings.items()
                       if _is_param_key(k)}, sort_keys=True)


class _GroupQueue:
    """Cases by physical parameter set, in order. A worker keeps to its group; an
    idle one takes the first group no other worker has, else helps the largest."""

    def __init__(self, todo) -> None:
        self.groups: dict[str, deque] = {}
        for item in todo:
            self.groups.setdefault(_physical_group(item[1]), deque()).append(item)

    def __bool__(self) -> bool:
        return bool(self.groups)

    def take(self, group: str | None, taken: set[str]) -> tuple[str, tuple]:
        if group not in self.groups:
            free = [g for g in self.groups if g not in taken]
            group = free[0] if free else max(self.groups,
                                             key=lambda g: len(self.groups[g]))
        item = self.groups[group].popleft()
        if not self.groups[group]:
            del self.groups[group]
        return group, item


def _run_processes(todo, record, workers: int, runner) -> None:
    import multiprocessing
    from multiprocessing.connection import wait

    # fork (where there is one) hands the workers the warm caches (reduced link,
    # feedforwards); spawn would rebuild them in every worker
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    ctx = multiprocessing.get_context(method)
    queue = _GroupQueue(todo)
    pool = [_Worker(ctx, runner) for _ in range(min(workers, len(todo)))]
    try:
        while queue or any(w.task for w in pool):
            for w in pool:
                if w.task is None and queue:
                    w.group, w.task = queue.take(w.group, {v.group for v in pool
                                                           if v is not w})
                    try:
                        w.conn.send(w.task[1])
                    except OSError:  # died meanwhile: its sentinel reports it below
                        pass
            busy = [w for w in pool if w.task is not None]
            ready = wait([w.conn for w in busy] + [w.process.sentinel for w in busy])
            for i, w in enumerate(pool):
                if w.task is None or (w.conn not in ready
                                      and w.process.sentinel not in ready):
                    continue
                try:
                    result = w.conn.recv() if w.conn.poll() else None
                except (EOFError, OSError):
                    result = None
                if result is not None:
                    record(*w.task, result)
                    w.task = None
                    continue
                w.process.join()
                record(*w.task, _died(w.process.exitcode))
                w.conn.close()
                pool[i] = _Worker(ctx, runner)  # a fresh worker for the rest
    except BaseException:
        for w in pool:
            w.stop(force=True)
        raise
    for w in pool:
        w.stop()


def _run_dask(todo, record, workers: int, scheduler: str, runner) -> None:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SweepSpecError("backend 'dask' needs dask.distributed: "
                             "pip install -e '.[dist]'") from None
    cluster, held = None, {"hit": False}
    if scheduler:
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
        except (OSError, TimeoutError) as err:
            raise SweepSpecError(f"dask scheduler {scheduler!r} is unreachable: "
                                 f"{err}") from None
    else:
        # the sweep records a worker's death and an interrupt itself (one line on
        # the command line): Dask's own warnings and tracebacks about them stay quiet
        with _held_interrupt() as held:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                   processes=True, dashboard_address=None,
                                   silence_logs=logging.CRITICAL)
            client = Client(cluster)
    try:
        if held["hit"]:  # Ctrl-C while the cluster started: stop now that it can close
            raise KeyboardInterrupt
        futs = client.map(_execute, [s for _, s in todo], [runner] * len(todo),
                          pure=False)
        index = {f.key: item for f, item in zip(futs, todo)}
        for fut in as_completed(futs):
            try:
                result = fut.result()
            except Exception as err:  # the worker died (Dask gave up on the task)
                result = {"status": "failed", "error": f"WorkerDied: {type(err).__name__}: "
                          f"{err}"}
            record(*index[fut.key], result)
    except BaseException:
        if cluster is not None:
            _close_workers_now(cluster)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _close_workers_now(cluster) -> None:
    """Close a LocalCluster's nannies with a 0.1 s timeout, their workers killed
    mid-task: the graceful close waits up to 4 s (measured) for workers whose task
    holds the GIL, and a nanny restarts a worker killed behind its back."""
    import asyncio

    async def close(nannies):
        await asyncio.gather(*(n.close(timeout=0.1) for n in nannies),
                             return_exceptions=True)

    # a second Ctrl-C would cancel the closes half done (Dask then reaps the workers
    # at exit, with a line each); bounded: a nanny restarting a worker that died just
    # before waits for it
    with _held_interrupt():
        try:
            cluster.sync(close, list(cluster.workers.values()), callback_timeout=2.0)
        except Exception:  # the graceful close that follows still runs
            pass


@contextmanager
def _held_interrupt():
    """Hold Ctrl-C back while Dask starts or stops a LocalCluster: a cluster
    interrupted while its nannies start cannot close, and Dask's exit-time cleanup
    prints a traceback. The yielded flag says whether one came (the start takes 1-2 s)."""
    held = {"hit": False}
    if threading.current_thread() is not threading.main_thread():
        yield held
        return

    def hold(signum, frame):
        held["hit"] = True

    previous = signal.signal(signal.SIGINT, hold)
    try:
        yield held
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def _interruptible(serial: bool):
    """Turn Ctrl-C into a flag plus a ``KeyboardInterrupt``, and in a serial sweep
    silence the process's output from then on: the interrupt lands inside the
    solver's user function, which reports it as a solver failure on stdout."""
    state = {"hit": False}
    saved: list[int] = []

    def handler(signum, frame):
        if not state["hit"]:
            state["hit"] = True
            if serial:
                sys.stdout.flush()
                sys.stderr.flush()
                null = os.open(os.devnull, os.O_WRONLY)
                saved.extend(os.dup(fd) for fd in (1, 2))
                for fd in (1, 2):
                    os.dup2(null, fd)
                os.close(null)
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield state  # signals reach the main thread only: nothing to install
        return
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield state
    finally:
        signal.signal(signal.SIGINT, previous)
        if saved:
            sys.stdout.flush()
            sys.stderr.flush()
            for fd, copy in zip((1, 2), saved):
                os.dup2(copy, fd)
                os.close(copy)


@dataclass
class SweepSummary:
    """Counts of a sweep run.

    Attributes
    ----------
    done, failed : int
        Cases finished (failed) in this run.
    skipped : int
        Cases already finished before this run (done or failed).
    csv : Path
        The aggregated table.
    failed_before : int
        Of the skipped cases, those recorded as failed (``retry_failed`` reruns them).
    first_error : str or None
        The first error of this run (in the order the cases finished), else the first
        recorded one in the spec's order, with the case's settings.
    """

    done: int
    failed: int
    skipped: int
    csv: Path
    failed_before: int = 0
    first_error: str | None = None

    def __str__(self) -> str:
        before = (f", {self.failed_before} of them failed (--retry-failed reruns them)"
                  if self.failed_before else "")
        text = (f"{self.done} done, {self.failed} failed, {self.skipped} skipped "
                f"(already finished{before}); table {self.csv}")
        return text if self.first_error is None else \
            f"{text}\nfirst failure: {self.first_error}"


def run_sweep(spec: dict | str | os.PathLike | SweepSpec, backend: str | None = None,
              workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, *, retry_failed: bool = False,
              runner: Callable[[dict], dict] = run_case, label: str = "sweep",
              unit: str = "case") -> SweepSummary:
    """Run (or resume) a sweep.

    Parameters
    ----------
    spec : dict, TOML text/file or SweepSpec
    backend : {"serial", "processes", "dask"}, optional
        Overrides the spec's backend.
    workers : int, optional
        Local processes / LocalCluster workers.
    scheduler : str, optional
        Address of a running Dask scheduler; without one a LocalCluster is started.
    progress : bool
        Show a progress bar.
    retry_failed : bool
        Run recorded failures again; by default they count as finished.
    runner : callable
        ``runner(settings) -> dict`` of scalar metrics for one case; default
        :func:`run_case`. Must be picklable (a module-level function) for the process
        backend without fork and for Dask.
    label, unit : str
        What the progress bar and the interrupt message call the study and one of its
        cases (a robustness study: "robustness", "run").

    Raises
    ------
    SweepSpecError
        An invalid spec or backend, or an unreachable Dask scheduler.
    SweepInterrupted
        Ctrl-C: the workers are stopped, finished cases are kept, ``results.csv`` is
        rewritten; the same call resumes.
    """
    sp = spec if isinstance(spec, SweepSpec) else parse_spec(spec)
    backend = backend or sp.backend
    if backend not in BACKENDS:
        raise SweepSpecError(f"backend = {backend!r}; allowed: {list(BACKENDS)}")
    workers = workers or sp.workers
    if not is_int(workers) or workers < 1:
        raise SweepSpecError(f"workers = {workers!r} must be an integer >= 1")
    scheduler = sp.scheduler if scheduler is None else scheduler
    if scheduler and backend != "dask":
        warnings.warn(f"scheduler {scheduler!r} is ignored: it applies to the dask backend, "
                      f"not {backend!r}", RuntimeWarning, stacklevel=2)
    cases_dir = sp.out / "cases"
    try:
        cases_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SweepSpecError(f"sweep.out = {str(sp.out)!r}: cannot create the results "
                             f"folder ({err.strerror or err})") from None
    todo, skipped, older = [], 0, set()
    failed_before, errors = 0, []  # errors: (recorded earlier?, case, error)
    current = versions()["lambda-exu"]
    queued = set()
    for settings in sp.cases:
        key = case_key(settings)
        rec = _finished(cases_dir, settings, key)
        if rec is not None and not (retry_failed and rec["status"] == "failed"):
            skipped += 1
            if rec["status"] == "failed":
                failed_before += 1
                errors.append((1, settings, rec.get("error")))
            made = rec.get("versions", {}).get("lambda-exu")
            if made != current:
                older.add(str(made))
        elif key not in queued:  # load = 0 and load = 0.0 in one spec: one run
            queued.add(key)
            todo.append((key, settings))
    if older:
        # kept, as every finished case: a rerun must not throw work away, but the
        # table then mixes versions (each case file records its own)
        warnings.warn(f"{sp.out}: finished cases of lambda-exu {', '.join(sorted(older))} "
                      f"are kept beside new ones of {current}; use a new out folder for "
                      "a table of one version", RuntimeWarning, stacklevel=2)
    done = failed = 0
    # no bar for nothing to do: tqdm would print its empty bar twice
    bar = tqdm(total=len(todo), desc=label, disable=not progress or not todo, unit=unit)

    def record(key, settings, result):
        nonlocal done, failed
        rec = {"key": key, "settings": settings, **result, "versions": versions()}
        try:
            model = case_params(settings)
            rec["params"] = model.to_dict()
            rec["plant_difference"] = case_plant(settings).difference(model)
        except ValueError:  # an invalid perturbed plant: the case failed on it
            pass
        write_text_atomic(cases_dir / f"{key}.json", to_json(rec, indent=1))
        done += result["status"] == "done"
        failed += result["status"] == "failed"
        if result["status"] == "failed":
            errors.append((0, settings, result.get("error")))
        bar.update(1)

    try:
        with _interruptible(serial=backend == "serial") as interrupt:
            try:
                if backend == "serial" or not todo:
                    for key, settings in todo:
                        result = _execute(settings, runner)
                        if interrupt["hit"]:  # the solver turned Ctrl-C into a failure
                            raise KeyboardInterrupt
                        record(key, settings, result)
                elif backend == "processes":
                    _run_processes(todo, record, workers, runner)
                else:
                    _run_dask(todo, record, workers, scheduler, runner)
            finally:
                bar.close()
    except KeyboardInterrupt:
        write_table(sp)
        total = len(sp.cases)
        kept = skipped + done + failed
        raise SweepInterrupted(f"stopped by Ctrl-C: {kept} of {total} {unit}s finished and "
                               f"kept in {sp.out}; run the same command again to resume"
                               ) from None
    table = write_table(sp)
    first = None
    if errors:
        _, case, error = min(errors, key=lambda e: e[0])  # this run's first, else earlier
        first = f"{case}: {error}"
    return SweepSummary(done, failed, skipped, table, failed_before, first)


def write_table(sp: SweepSpec) -> Path:
    """Aggregate all finished case files of a sweep, done and failed, into
    ``results.csv`` (atomic), in the spec's order: key, status, the keys any case
    sets (empty where a case leaves one at its default), the metrics, the error.

    Parameters
    ----------
    sp : SweepSpec
    """
    # every case's keys before the metrics (a [[list]] entry's own keys came after
    # them); a key a case does not set is empty there: its default
    columns = dict.fromkeys(k for settings in sp.cases for k in settings)
    rows = []
    for settings in sp.cases:
        key = case_key(settings)
        rec = _load_result(sp.out / "cases" / f"{key}.json", key)
        if rec is None:
            continue
        row = {"key": key, "status": rec["status"], **dict.fromkeys(columns, ""),
               **settings, **rec.get("metrics", {}), "error": rec.get("error", "")}
        rows.append(row)
    return write_csv_atomic(sp.out / "results.csv", rows)

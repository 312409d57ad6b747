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

A case's file is named by the hash of its settings and written atomically, so a killed
sweep resumes where it stopped; a file that does not parse or does not match its hash is
recomputed; a failing case is recorded with its error and the others go on.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import tomllib
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from ..controllers.curvature import HIGH_PASS, LQR_AGGRESSIVENESS
from ..inversion.trajectories import TRAJECTORY_NAMES
from ..models.parameters import ManipulatorParameters
from ..storage import versions, write_csv_atomic, write_text_atomic
from ..exceptions import SweepSpecError

SETTINGS: dict[str, tuple[type, ...]] = {
    "case": (int,), "trajectory": (str,), "load": (int, float), "curvature": (str,),
    "Pcc": (int, float), "aggressiveness": (int, float), "high_pass": (int, float),
    "measure": (str,),
    "seed": (int,), "friction": (bool,),
}
CHOICES = {"case": (1, 2, 3, 4), "trajectory": TRAJECTORY_NAMES,
           "curvature": ("off", "p", "lqr"), "measure": ("ideal", "camera")}
DEFAULTS = {"case": 1, "trajectory": "line-0.5", "load": 0.0, "curvature": "off",
            "Pcc": 1.0, "aggressiveness": LQR_AGGRESSIVENESS, "high_pass": HIGH_PASS,
            "measure": "ideal", "seed": 0,
            "friction": True}
BACKENDS = ("serial", "processes", "dask")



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
    if len(parts) != 3 or parts[1] not in groups:
        raise SweepSpecError(f"unknown parameter {name!r}; physical parameters are "
                             f"'params.<group>.<field>' with group in {sorted(groups)}")
    fields = {f.name for f in dataclasses.fields(groups[parts[1]].default_factory)}
    if parts[2] not in fields:
        raise SweepSpecError(f"unknown parameter {name!r}; fields of {parts[1]!r}: "
                             f"{sorted(fields)}")
    return parts[1], parts[2]


def _check_value(name: str, value: Any) -> None:
    if name.startswith("params."):
        _param_field(name)
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise SweepSpecError(f"{name} = {value!r} must be a number")
        return
    if name not in SETTINGS:
        raise SweepSpecError(f"unknown parameter {name!r}; allowed: {sorted(SETTINGS)} "
                             "or 'params.<group>.<field>'")
    types = SETTINGS[name]
    if isinstance(value, bool) and bool not in types or not isinstance(value, types):
        raise SweepSpecError(f"{name} = {value!r} has the wrong type; expected "
                             f"{' or '.join(t.__name__ for t in types)}")
    if name in CHOICES and value not in CHOICES[name]:
        raise SweepSpecError(f"{name} = {value!r}; allowed: {list(CHOICES[name])}")


def parse_spec(spec: dict | str | os.PathLike) -> SweepSpec:
    """Validate a spec (dict, TOML text or TOML file) and expand its grid.

    Raises
    ------
    SweepSpecError
        Naming the offending entry: unknown parameter, empty grid or list, wrong type,
        unknown backend.
    """
    if not isinstance(spec, dict):
        text = Path(spec).read_text() if Path(str(spec)).exists() else str(spec)
        try:
            spec = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise SweepSpecError(f"sweep spec is not valid TOML: {err}") from None
    unknown = set(spec) - {"sweep", "base", "grid", "list"}
    if unknown:
        raise SweepSpecError(f"unknown section(s) {sorted(unknown)}; allowed: sweep, "
                             "base, grid, list")
    meta = dict(spec.get("sweep", {}))
    backend = meta.pop("backend", "serial")
    if backend not in BACKENDS:
        raise SweepSpecError(f"sweep.backend = {backend!r}; allowed: {list(BACKENDS)}")
    workers = meta.pop("workers", 2)
    if not isinstance(workers, int) or workers < 1:
        raise SweepSpecError(f"sweep.workers = {workers!r} must be an integer >= 1")
    out = Path(meta.pop("out", "results/sweep"))
    scheduler = str(meta.pop("scheduler", ""))
    if meta:
        raise SweepSpecError(f"unknown sweep option(s) {sorted(meta)}; allowed: out, "
                             "backend, workers, scheduler")
    base = dict(spec.get("base", {}))
    for k, v in base.items():
        _check_value(k, v)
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
                _check_value(k, v)
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            cases.append({**base, **dict(zip(keys, combo))})
    for i, entry in enumerate(lists):
        if not isinstance(entry, dict) or not entry:
            raise SweepSpecError(f"list entry {i} must be a non-empty table")
        for k, v in entry.items():
            _check_value(k, v)
        cases.append({**base, **entry})
    return SweepSpec(tuple(cases), out, backend, workers, scheduler)


def case_key(settings: dict) -> str:
    """Stable hash of a case's settings (defaults filled in)."""
    full = {**DEFAULTS, **settings}
    return hashlib.sha256(json.dumps(full, sort_keys=True).encode()).hexdigest()[:16]


def case_params(settings: dict) -> ManipulatorParameters:
    """Reference parameters with the case's 'params.<group>.<field>' overrides."""
    over: dict[str, dict] = {}
    for k, v in settings.items():
        if k.startswith("params."):
            group, name = _param_field(k)
            over.setdefault(group, {})[name] = v
    base = ManipulatorParameters().to_dict()
    for group, vals in over.items():
        base[group].update(vals)
    return ManipulatorParameters.from_dict(base)


def run_case(settings: dict) -> dict:
    """One case of a sweep: pure (settings in, metrics out), picklable, no global state.

    Returns a dict with the flattened scalar metrics of the run
    (:meth:`~lambda_exu.controllers.closed_loop.RunMetrics.flat`).
    """
    from ..controllers.cases import get_case
    from ..controllers.closed_loop import run_closed_loop
    from ..inversion.cache import cached_feedforward

    from ..controllers.settings import RunSettings

    params = case_params(settings)
    st = RunSettings.from_dict({k: v for k, v in settings.items()
                                if not k.startswith("params.")})
    ff = cached_feedforward(params, st.trajectory, get_case(st.case).feedforward)
    run = run_closed_loop(st, params=params, feedforward=ff)
    out = run.metrics.flat()
    return out


def _load_result(path: Path, key: str) -> dict | None:
    """A finished result, or None when missing, partial, corrupt or of another case."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(rec, dict) or rec.get("key") != key or rec.get("status") not in (
            "done", "failed"):
        return None
    return rec


def _execute(settings: dict) -> dict:
    from threadpoolctl import threadpool_limits

    try:
        # one BLAS thread in every backend: the thread count changes the round-off of
        # the FE invariants (1e-16), which stick-slip friction amplifies to 1e-8
        with threadpool_limits(limits=1):
            return {"status": "done", "metrics": run_case(settings)}
    except Exception as err:  # a failing case is recorded, the sweep goes on
        return {"status": "failed", "error": f"{type(err).__name__}: {err}",
                "traceback": traceback.format_exc(limit=5)}


@dataclass
class SweepSummary:
    done: int
    failed: int
    skipped: int
    csv: Path

    def __str__(self) -> str:
        return (f"{self.done} done, {self.failed} failed, {self.skipped} skipped "
                f"(already finished); table {self.csv}")


def run_sweep(spec: dict | str | os.PathLike | SweepSpec, backend: str | None = None,
              workers: int | None = None, scheduler: str | None = None,
              progress: bool = True) -> SweepSummary:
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
    """
    sp = spec if isinstance(spec, SweepSpec) else parse_spec(spec)
    backend = backend or sp.backend
    if backend not in BACKENDS:
        raise SweepSpecError(f"backend = {backend!r}; allowed: {list(BACKENDS)}")
    workers = workers or sp.workers
    scheduler = sp.scheduler if scheduler is None else scheduler
    cases_dir = sp.out / "cases"
    cases_dir.mkdir(parents=True, exist_ok=True)
    todo, skipped = [], 0
    for settings in sp.cases:
        key = case_key(settings)
        if _load_result(cases_dir / f"{key}.json", key) is not None:
            skipped += 1
        else:
            todo.append((key, settings))
    done = failed = 0
    bar = tqdm(total=len(todo), desc="sweep", disable=not progress, unit="case")

    def record(key, settings, result):
        nonlocal done, failed
        rec = {"key": key, "settings": settings, **result, "versions": versions()}
        write_text_atomic(cases_dir / f"{key}.json", json.dumps(rec, indent=1))
        done += result["status"] == "done"
        failed += result["status"] == "failed"
        bar.update(1)

    if backend == "serial" or not todo:
        for key, settings in todo:
            record(key, settings, _execute(settings))
    elif backend == "processes":
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # fork (where there is one) hands the workers the warm caches (reduced link,
        # feedforwards); spawn would rebuild them in every worker
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        ctx = multiprocessing.get_context(method)
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futs = {pool.submit(_execute, s): (k, s) for k, s in todo}
            for fut in as_completed(futs):
                record(*futs[fut], fut.result())
    else:
        try:
            from dask.distributed import Client, LocalCluster, as_completed
        except ImportError:
            raise SweepSpecError("backend 'dask' needs dask.distributed: "
                                 "pip install -e '.[dist]'") from None
        cluster = None
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                   processes=True, dashboard_address=None)
            client = Client(cluster)
        try:
            futs = client.map(_execute, [s for _, s in todo], pure=False)
            index = {f.key: item for f, item in zip(futs, todo)}
            for fut in as_completed(futs):
                record(*index[fut.key], fut.result())
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    bar.close()
    table = write_table(sp)
    return SweepSummary(done, failed, skipped, table)


def write_table(sp: SweepSpec) -> Path:
    """Aggregate all finished case files of a sweep into ``results.csv`` (atomic)."""
    rows = []
    for settings in sp.cases:
        key = case_key(settings)
        rec = _load_result(sp.out / "cases" / f"{key}.json", key)
        if rec is None:
            continue
        row = {"key": key, "status": rec["status"], **settings,
               **rec.get("metrics", {}), "error": rec.get("error", "")}
        rows.append(row)
    return write_csv_atomic(sp.out / "results.csv", rows)

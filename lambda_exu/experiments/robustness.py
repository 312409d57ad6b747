"""Robustness under model error: Monte Carlo and one-at-a-time (tornado) studies in
which every plant sample differs from the model the feedforward and the controllers
are designed on.

The model is the nominal parameter set of a configuration (the reference rig with its
``params.*`` values); each sample perturbs only the PLANT (``plant.<group>.<field>``
sweep keys), so the feedforward is computed once per model, never per sample. The
studies run on the sweep driver (:func:`~lambda_exu.experiments.sweep.run_sweep`):
serial, local processes or Dask, resumable, a failing or killed sample recorded with
its error.

Spec (TOML, the sweep format plus a ``[robustness]`` and a ``[perturb]`` table)::

    [robustness]
    out = "results/robustness/line"   # relative to the spec file's folder
    backend = "processes"             # serial | processes | dask
    workers = 2
    samples = 64                      # Monte Carlo plants per configuration
    seed = 1                          # sample i draws from rng(seed, i, parameter)
    oat = 0.05                        # one-at-a-time step for the tornado; 0 = none

    [base]                            # sweep settings shared by all configurations
    trajectory = "line-0.5"

    [grid]                            # configurations (sweep keys, cartesian product)
    case = [1, 4]
    curvature = ["off", "p", "lqr"]

    [perturb]                         # parameter = {distribution, relative|absolute}
    youngs_modulus = {relative = 0.05}                    # normal, 1 sigma = 5 %
    damping = {distribution = "lognormal", factor = 2.0}  # 1 sigma = x/ 2
    rail_offset = {distribution = "uniform", absolute = 1e-3}   # +-1 mm

Distributions: ``normal`` (``relative`` or ``absolute`` is one sigma), ``uniform``
(the half-width) and ``lognormal`` (``factor`` is the one-sigma factor; keeps positive
parameters positive). The one-at-a-time study sets each parameter alone to
nominal * (1 +- oat), or nominal +- its ``absolute`` size.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import statistics
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .._checks import is_int, is_real, named_fields, plain_fields
from ..exceptions import SweepSpecError
from ..models.parameters import ManipulatorParameters
from ..storage import from_json, to_json, versions, write_csv_atomic, write_text_atomic
from .sweep import (BACKENDS, DEFAULTS, SweepSpec, SweepSummary, case_key, case_params,
                    check_key, parse_spec, read_spec, run_case, run_sweep)

__all__ = ["DISTRIBUTIONS", "METRICS", "PERTURBATIONS", "Perturbation",
           "RobustnessResult", "RobustnessSpec", "draw", "parse_robustness",
           "percentiles", "run_robustness", "run_sample", "tornado"]

#: what a user would doubt, by name -> the fields it changes. A name with several
#: fields scales them with one common factor (friction: Fs >= Fc stays true).
#: ``load_mass`` changes the configuration's extra load (the ``load`` setting).
PERTURBATIONS: dict[str, tuple[str, ...]] = {
    "youngs_modulus": ("long_link.youngs_modulus",),
    "density": ("long_link.density",),
    "damping": ("long_link.damping_ratio",),   # stiffness-proportional beta follows it
    "end_effector_mass": ("end_effector.mass",),
    "load_mass": ("load",),
    "load_position": ("extra_load.position",),
    "mover_mass": ("rails.mover_mass",),
    "friction": ("friction.coulomb", "friction.static", "friction.viscous"),
    "coulomb": ("friction.coulomb",),
    "static": ("friction.static",),
    "stribeck_velocity": ("friction.stribeck_velocity",),
    "viscous": ("friction.viscous",),
    "force_constant": ("drive.force_constant",),
    "gauge_position": ("gauge.position",),
    # the gauge factor: the shunt calibration assumes the nominal one, so an error in it
    # stays (an amplifier gain error is calibrated out)
    "gauge_gain": ("gauge.gauge_factor",),
    "rail_offset": ("rails.center2",),
}
DISTRIBUTIONS = ("normal", "uniform", "lognormal")
#: per-sample metrics summarised per configuration (SI: m)
METRICS = ("e_rms", "e_max", "end_overshoot", "mover_e_rms_1", "mover_e_rms_2",
           "mover_e_max_1", "mover_e_max_2")
_LABELS = ("study", "sample", "parameter", "delta", "config")


@named_fields
@dataclass(frozen=True)
class Perturbation:
    """Error model of one parameter.

    Attributes
    ----------
    name : str
        A key of :data:`PERTURBATIONS` or ``plant.<group>.<field>``.
    fields : tuple of str
        The ``<group>.<field>`` entries (or ``load``) it changes.
    distribution : {"normal", "uniform", "lognormal"}
    size : float
        One sigma (normal), half-width (uniform), relative [-] or absolute [SI unit of
        the field]; for lognormal the one-sigma factor (> 1).
    relative : bool
        ``size`` is a fraction of the nominal value.
    """

    name: str
    fields: tuple[str, ...]
    distribution: str = "normal"
    size: float = 0.05
    relative: bool = True

    def __post_init__(self) -> None:
        plain_fields(self)
        where = f"perturb.{self.name}"
        if self.distribution not in DISTRIBUTIONS:
            raise SweepSpecError(f"{where}.distribution = {self.distribution!r}; "
                                 f"allowed: {list(DISTRIBUTIONS)}")
        ok = is_real(self.size) and math.isfinite(self.size)
        if self.distribution == "lognormal":
            if not (ok and 1.0 < self.size <= 10.0):
                raise SweepSpecError(f"{where}.factor = {self.size!r} is outside the "
                                     "allowed range (1, 10]")
        elif self.relative:
            # 1: a relative error of 100 % reaches zero; beyond it a sign flips
            if not (ok and 0.0 < self.size < 1.0):
                raise SweepSpecError(f"{where}.relative = {self.size!r} is outside the "
                                     "allowed range (0, 1)")
        elif not (ok and self.size > 0.0):
            raise SweepSpecError(f"{where}.absolute = {self.size!r} is outside the "
                                 "allowed range (0, inf)")
        if not self.relative and len(self.fields) > 1:
            raise SweepSpecError(f"{where} changes {len(self.fields)} fields with one "
                                 "common factor: give 'relative', not 'absolute'")

    def value(self, nominal: float, z: float) -> float:
        """The perturbed value [SI unit of the field].

        Parameters
        ----------
        nominal : float
            The model's value [SI].
        z : float
            Standard draw: N(0, 1) for normal and lognormal, U(-1, 1) for uniform.
        """
        if self.distribution == "lognormal":
            return nominal * self.size ** z
        return nominal * (1.0 + self.size * z) if self.relative else nominal + self.size * z

    def step(self, nominal: float, sign: float, oat: float) -> float:
        """One-at-a-time value: nominal (1 + sign oat), or nominal + sign size [SI].

        Parameters
        ----------
        nominal : float
            The model's value [SI].
        sign : float
            -1 or +1.
        oat : float
            Relative step [-] (for a relative error; an absolute one steps by ``size``).
        """
        return nominal * (1.0 + sign * oat) if self.relative else nominal + sign * self.size


@dataclass(frozen=True)
class RobustnessSpec:
    """A validated robustness study.

    Attributes
    ----------
    configs : tuple of dict
        Sweep settings of each configuration (its nominal model and plant).
    perturbations : tuple of Perturbation
    samples : int
        Monte Carlo plants per configuration.
    seed : int
    oat : float
        One-at-a-time step [-]; 0 skips the tornado.
    out : Path
    backend, workers, scheduler
        As in a sweep.
    """

    configs: tuple[dict, ...]
    perturbations: tuple[Perturbation, ...]
    samples: int
    seed: int
    oat: float
    out: Path
    backend: str = "serial"
    workers: int = 2
    scheduler: str = ""


def _perturbation(name: str, entry: Any) -> Perturbation:
    if name in PERTURBATIONS:
        fields = PERTURBATIONS[name]
    elif name.startswith("plant."):
        try:
            check_key(name, 0.0)  # a known plant.<group>.<field> a run takes
        except SweepSpecError as err:
            msg = str(err)  # the model's fields named as the study's keys
            raise SweepSpecError(f"perturb.{msg}" if msg.startswith(name) else msg
                                 ) from None
        fields = (name.removeprefix("plant."),)
    else:
        raise SweepSpecError(f"unknown perturbation {name!r}; allowed: "
                             f"{sorted(PERTURBATIONS)} or 'plant.<group>.<field>'")
    if not isinstance(entry, dict):
        raise SweepSpecError(f"perturb.{name} = {entry!r} must be a table such as "
                             "{relative = 0.05}")
    entry = dict(entry)
    dist = entry.pop("distribution", "normal")
    sizes = {k: entry.pop(k) for k in ("relative", "absolute", "factor") if k in entry}
    if entry:
        raise SweepSpecError(f"unknown key(s) {sorted(entry)} in perturb.{name}; "
                             "allowed: distribution, relative, absolute, factor")
    need = ("factor",) if dist == "lognormal" else ("relative", "absolute")
    if len(sizes) != 1 or next(iter(sizes)) not in need:
        raise SweepSpecError(f"perturb.{name} ({dist}) needs exactly one of "
                             f"{' or '.join(need)}, got {sorted(sizes) or 'none'}")
    (kind, size), = sizes.items()
    return Perturbation(name, fields, dist, size, kind != "absolute")


def parse_robustness(spec: dict | str | os.PathLike) -> RobustnessSpec:
    """Validate a robustness spec (dict, TOML text or file).

    Parameters
    ----------
    spec : dict, str or path-like
        A dict, TOML text or the path of a TOML file; a relative ``out`` resolves
        against the file's folder.

    Raises
    ------
    SweepSpecError
        One line naming the offending value and what is allowed.
    """
    data, root = read_spec(spec, "robustness spec")
    unknown = set(data) - {"robustness", "base", "grid", "list", "perturb"}
    if unknown:
        raise SweepSpecError(f"unknown section(s) {sorted(unknown)}; allowed: robustness, "
                             "base, grid, list, perturb")
    meta = dict(data.get("robustness", {}))
    samples = meta.pop("samples", 64)
    if not is_int(samples) or samples < 0:
        raise SweepSpecError(f"robustness.samples = {samples!r} must be an integer >= 0")
    seed = meta.pop("seed", 0)
    if not is_int(seed) or seed < 0:
        raise SweepSpecError(f"robustness.seed = {seed!r} must be an integer >= 0")
    oat = meta.pop("oat", 0.05)
    if not is_real(oat) or not 0 <= oat < 1:
        raise SweepSpecError(f"robustness.oat = {oat!r} is outside the allowed range "
                             "[0, 1)")
    sweep_meta = {k: meta.pop(k) for k in ("out", "backend", "workers", "scheduler")
                  if k in meta}
    sweep_meta.setdefault("out", "results/robustness")
    if meta:
        raise SweepSpecError(f"unknown robustness option(s) {sorted(meta)}; allowed: out, "
                             "backend, workers, scheduler, samples, seed, oat")
    perturb = data.get("perturb", {})
    if not isinstance(perturb, dict) or not perturb:
        raise SweepSpecError("the spec has no [perturb] entries: name at least one "
                             f"parameter of {sorted(PERTURBATIONS)}")
    perts = tuple(_perturbation(k, v) for k, v in perturb.items())
    sweep = {"sweep": sweep_meta, **{k: data[k] for k in ("base", "grid", "list")
                                     if k in data}}
    if "grid" not in sweep and "list" not in sweep:
        # one configuration: the base settings (a sweep needs a non-empty entry)
        sweep["list"] = [dict(data.get("base", {})) or {"case": DEFAULTS["case"]}]
    # relative paths resolve against the spec's folder, as in a sweep
    sweep["sweep"]["out"] = str(root / sweep_meta["out"])
    sp = parse_spec(sweep)
    models = [case_params(config) for config in sp.cases]
    for pert in perts:
        # scaled, zero stays zero: the study ranked it, with no effect, first
        if (pert.relative or pert.distribution == "lognormal") and all(
                _nominal(model, config, f) == 0.0
                for model, config in zip(models, sp.cases) for f in pert.fields):
            raise SweepSpecError(
                f"perturb.{pert.name}: {' and '.join(pert.fields)} = 0 in every "
                "configuration, which a relative spread leaves at 0; allowed: a "
                "configuration where it is not 0")
    if samples == 0 and oat == 0:
        raise SweepSpecError("robustness.samples = 0 and robustness.oat = 0: nothing "
                             "to run")
    return RobustnessSpec(sp.cases, perts, samples, seed, float(oat), sp.out, sp.backend,
                          sp.workers, sp.scheduler)


def draw(seed: int, sample: int, name: str, distribution: str) -> float:
    """The standard draw of one parameter in one sample: N(0, 1), or U(-1, 1) for
    ``uniform``. Seeded by (seed, sample, parameter name), so a sample does not change
    when samples or parameters are added to a study.

    Parameters
    ----------
    seed : int
        The study's seed.
    sample : int
        Sample index.
    name : str
        Perturbation name.
    distribution : {"normal", "uniform", "lognormal"}
    """
    rng = np.random.default_rng([seed, sample, zlib.crc32(name.encode())])
    return float(rng.uniform(-1.0, 1.0) if distribution == "uniform"
                 else rng.standard_normal())


def _nominal(model: ManipulatorParameters, config: dict, field: str) -> float:
    if field == "load":
        return float(config.get("load", 0.0))
    group, name = field.split(".")
    return float(getattr(getattr(model, group), name))


def _apply(config: dict, values: dict[str, float]) -> dict:
    """Sweep settings of a plant: the configuration plus ``plant.*`` (and ``load``)."""
    s = dict(config)
    for field, v in values.items():
        s["load" if field == "load" else f"plant.{field}"] = v
    return s


def _config_label(config: dict, varying: list[str]) -> str:
    # a lone configuration's label is part of its cases' keys: renamed, a rerun would
    # not find what an earlier run wrote
    return " ".join(f"{k}={config[k]}" for k in varying) or "nominal"


def _cases(rs: RobustnessSpec) -> list[dict]:
    """Every plant of the study, plant-major: the configurations of one plant follow
    each other, so a worker reuses that plant's reduced link (cached per parameter
    set) instead of rebuilding it for every configuration. The nominal and the
    one-at-a-time plants come first, then the samples in order, so that a study
    stopped early has its tornado and the first samples of every configuration."""
    varying = [k for k in rs.configs[0] if any(c.get(k) != rs.configs[0].get(k)
                                                for c in rs.configs)]
    models = [case_params(c) for c in rs.configs]
    nominal = [{f: _nominal(m, c, f) for p in rs.perturbations for f in p.fields}
               for m, c in zip(models, rs.configs)]
    labels = [_config_label(c, varying) for c in rs.configs]
    plants: list[tuple[dict, Callable[[dict], dict]]] = [({"study": "nominal"},
                                                          lambda nom: {})]
    if rs.oat > 0:
        for p in rs.perturbations:
            for sign in (-1.0, 1.0):
                plants.append(({"study": "oat", "parameter": p.name, "delta": sign},
                               lambda nom, p=p, sign=sign: {
                                   f: p.step(nom[f], sign, rs.oat) for f in p.fields}))
    for i in range(rs.samples):
        z = {p.name: draw(rs.seed, i, p.name, p.distribution) for p in rs.perturbations}
        plants.append(({"study": "mc", "sample": i}, lambda nom, z=z: {
            f: p.value(nom[f], z[p.name]) for p in rs.perturbations for f in p.fields}))
    return [{**_apply(config, values(nom)), **label, "config": name}
            for label, values in plants
            for config, nom, name in zip(rs.configs, nominal, labels)]


def run_sample(settings: dict) -> dict:
    """One plant of a study: :func:`~lambda_exu.experiments.sweep.run_case` without
    the study's labels, plus its wall time [s] (``wall_time``).

    Parameters
    ----------
    settings : dict
        Sweep keys of the plant and the study's labels (study, sample, parameter,
        delta, config).
    """
    t = time.perf_counter()
    out = run_case({k: v for k, v in settings.items() if k not in _LABELS})
    return {**out, "wall_time": time.perf_counter() - t}


def percentiles(rows: list[dict], metrics: tuple[str, ...] = METRICS,
                q: tuple[float, ...] = (50, 90, 99)) -> list[dict]:
    """P50 / P90 / P99 (linear interpolation between order statistics) of the Monte
    Carlo samples per configuration and metric; failed samples are counted, not used.

    Parameters
    ----------
    rows : list of dict
        Per-sample records: ``config``, ``study``, ``status`` and the metrics.
    metrics : tuple of str
    q : tuple of float
        Percentiles [%].

    Returns
    -------
    list of dict
        One row per (configuration, metric): ``n``, ``failed``, ``nominal``, ``mean``,
        ``P<q>``.
    """
    out = []
    for config in dict.fromkeys(r["config"] for r in rows):
        mine = [r for r in rows if r["config"] == config]
        mc = [r for r in mine if r["study"] == "mc"]
        ok = [r for r in mc if r["status"] == "done"]
        nominal = next((r for r in mine if r["study"] == "nominal"
                        and r["status"] == "done"), {})
        for m in metrics:
            vals = np.array([float(r[m]) for r in ok if m in r and r[m] != ""])
            row = {"config": config, "metric": m, "n": int(vals.size),
                   "failed": len(mc) - len(ok), "nominal": nominal.get(m, math.nan),
                   "mean": float(vals.mean()) if vals.size else math.nan}
            for p in q:
                row[f"P{p:g}"] = float(np.percentile(vals, p)) if vals.size else math.nan
            out.append(row)
    return out


def tornado(rows: list[dict], metric: str = "e_max") -> list[dict]:
    """One-at-a-time sensitivity per configuration: ``metric`` at -oat and +oat of
    each parameter against the nominal plant, sorted by the effect, the larger of
    |minus - nominal| and |plus - nominal|. (Not by |plus - minus|: where the
    feedforward matches the nominal plant exactly, e_max is smallest there and a
    parameter that raises it both ways would rank last.)

    Parameters
    ----------
    rows : list of dict
        Per-plant records: ``config``, ``study``, ``status``, ``parameter``, ``delta``
        and the metric.
    metric : str
        Column to compare, e.g. ``"e_max"`` [m].

    Returns
    -------
    list of dict
        Per (configuration, parameter): ``nominal``, ``minus``, ``plus``, ``effect``.
    """
    out = []
    for config in dict.fromkeys(r["config"] for r in rows):
        mine = [r for r in rows if r["config"] == config and r["status"] == "done"]
        nominal = next((float(r[metric]) for r in mine if r["study"] == "nominal"),
                       math.nan)
        lines = []
        for name in dict.fromkeys(r["parameter"] for r in mine if r["study"] == "oat"):
            at = {float(r["delta"]): float(r[metric]) for r in mine
                  if r["study"] == "oat" and r["parameter"] == name}
            low, high = at.get(-1.0, math.nan), at.get(1.0, math.nan)
            effect = max(abs(low - nominal), abs(high - nominal))
            lines.append({"config": config, "parameter": name, "nominal": nominal,
                          "minus": low, "plus": high, "effect": effect})
        out += sorted(lines, key=lambda r: -r["effect"] if not math.isnan(r["effect"])
                      else math.inf)
    return out


@dataclass(frozen=True)
class RobustnessResult:
    """What a study wrote.

    Attributes
    ----------
    summary : SweepSummary
        Done / failed / skipped counts of this run.
    samples_csv, percentiles_csv, tornado_csv, summary_json : Path
    box_png, tornado_png : Path or None
        The plots (None when there was nothing to plot).
    percentiles : list of dict
        :func:`percentiles` rows.
    tornado : list of dict
        :func:`tornado` rows (e_max).
    """

    summary: SweepSummary
    samples_csv: Path
    percentiles_csv: Path
    tornado_csv: Path
    summary_json: Path
    box_png: Path | None
    tornado_png: Path | None
    percentiles: list[dict]
    tornado: list[dict]

    def most_sensitive(self) -> dict[str, str]:
        """The parameter with the largest one-at-a-time e_max effect, per
        configuration."""
        best: dict[str, str] = {}
        for r in self.tornado:
            best.setdefault(r["config"], r["parameter"])
        return best


def _read_rows(sp: SweepSpec) -> list[dict]:
    rows = []
    for settings in sp.cases:
        key = case_key(settings)
        try:
            rec = from_json((sp.out / "cases" / f"{key}.json").read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if rec.get("key") != key or rec.get("status") not in ("done", "failed"):
            continue
        rows.append({"parameter": "", "delta": 0.0, "sample": -1, **settings,
                     "status": rec["status"], **rec.get("metrics", {}),
                     "error": rec.get("error", "")})
    return rows


def _plots(rows: list[dict], torn: list[dict], oat: float,
           out: Path) -> tuple[Path | None, Path | None]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plotting import log_axis

    configs = list(dict.fromkeys(r["config"] for r in rows))
    mc = [r for r in rows if r["study"] == "mc" and r["status"] == "done"]
    box = None
    if mc:
        panels = (("e_max", "e_max"), ("e_rms", "e_rms"), ("end_overshoot", "end overshoot"),
                  ("mover_e_max", "mover e_max (larger mover)"))
        fig, axes = plt.subplots(len(panels), 1, figsize=(max(6, 0.9 * len(configs)), 11),
                                 sharex=True)
        for ax, (m, title) in zip(axes, panels):
            data = []
            for c in configs:
                if m == "mover_e_max":
                    v = [1e3 * max(r["mover_e_max_1"], r["mover_e_max_2"]) for r in mc
                         if r["config"] == c]
                else:
                    v = [1e3 * r[m] for r in mc if r["config"] == c]
                data.append(v or [math.nan])
            ax.boxplot(data, whis=(1, 99), showfliers=True)
            ax.set_ylabel(f"{title} [mm]")
            log_axis(ax)
            ax.grid(True, which="both", alpha=0.3)
        axes[-1].set_xticks(range(1, len(configs) + 1), configs, rotation=30, ha="right",
                            fontsize=8)
        axes[0].set_title(f"Monte Carlo plants ({len(mc)} runs); whiskers P1-P99")
        fig.tight_layout()
        box = out / "distributions.png"
        fig.savefig(box, dpi=110)
        plt.close(fig)
    tor = None
    if torn:
        n = len(configs)
        cols = min(n, 4)
        nrows = math.ceil(n / cols)
        fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.2 * nrows),
                                 squeeze=False)
        for ax, c in zip(axes.flat, configs):
            lines = [r for r in torn if r["config"] == c][::-1]
            if not lines:
                ax.set_visible(False)
                continue
            y = np.arange(len(lines))
            nom = 1e3 * lines[0]["nominal"]
            # side by side: with a matched feedforward both often raise e_max
            ax.barh(y - 0.2, [1e3 * r["minus"] - nom for r in lines], height=0.4,
                    left=nom, color="C0", label=f"-{100 * oat:g} %")
            ax.barh(y + 0.2, [1e3 * r["plus"] - nom for r in lines], height=0.4,
                    left=nom, color="C3", label=f"+{100 * oat:g} %")
            ax.axvline(nom, color="k", lw=1.2, label="nominal plant")
            # the nominal line off the frame when all bars go one way: the bars' base is
            # a sticky edge, which margins do not pass without this
            ax.use_sticky_edges = False
            ax.margins(x=0.12)
            ax.set_yticks(y, [r["parameter"] for r in lines], fontsize=8)
            if n > 1:  # one configuration is labelled "nominal": not the nominal plant
                ax.set_title(c, fontsize=9)
            ax.set_xlabel("e_max [mm]", fontsize=8)
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        # below the panels: inside, the legend covered bars
        fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="lower center", ncol=3,
                   fontsize=8, frameon=False)
        fig.suptitle(f"One at a time: each plant parameter\n{100 * oat:g} % below and "
                     "above the model's", fontsize=9)
        fig.tight_layout(rect=(0, 0.06 / nrows + 0.03, 1, 1))
        tor = out / "tornado.png"
        fig.savefig(tor, dpi=110)
        plt.close(fig)
    return box, tor


def run_robustness(spec: dict | str | os.PathLike | RobustnessSpec,
                   backend: str | None = None, workers: int | None = None,
                   scheduler: str | None = None, progress: bool = True, *,
                   retry_failed: bool = False,
                   runner: Callable[[dict], dict] = run_sample) -> RobustnessResult:
    """Run (or resume) a robustness study and write its tables and plots.

    Parameters
    ----------
    spec : dict, TOML text/file or RobustnessSpec
    backend : {"serial", "processes", "dask"}, optional
        Overrides the spec's backend.
    workers : int, optional
    scheduler : str, optional
        Dask scheduler address.
    progress : bool
        Show a progress bar.
    retry_failed : bool
        Run recorded failures again.
    runner : callable
        ``runner(settings) -> dict`` for one plant; default :func:`run_sample` (a
        closed-loop run). Other runners serve tests and custom studies.

    Returns
    -------
    RobustnessResult
        Files under ``out``: ``results.csv`` (one row per plant: its settings, the
        perturbed values, status, metrics in SI), ``percentiles.csv``,
        ``tornado.csv``, ``summary.json``, ``distributions.png``, ``tornado.png``.

    Raises
    ------
    SweepSpecError
        An invalid spec.
    SweepInterrupted
        Ctrl-C; the finished plants are kept and the same call resumes.
    """
    rs = spec if isinstance(spec, RobustnessSpec) else parse_robustness(spec)
    if backend is not None and backend not in BACKENDS:
        raise SweepSpecError(f"backend = {backend!r}; allowed: {list(BACKENDS)}")
    sp = SweepSpec(tuple(_cases(rs)), rs.out, rs.backend, rs.workers, rs.scheduler)
    if runner is run_sample:
        # the feedforward of each model, computed here once: forked workers inherit it,
        # the others load it from the disk cache; no plant sample computes one
        from ..controllers.cases import get_case
        from ..inversion.cache import cached_feedforward

        for config in {json.dumps(c, sort_keys=True): c for c in rs.configs}.values():
            s = {**DEFAULTS, **config}
            kinds = {get_case(s["case"]).feedforward}
            if s["curvature"] == "lqr":
                kinds.add("elastic")  # the LQR's Bryson scales (see run_case)
            for kind in sorted(kinds):
                cached_feedforward(case_params(config), s["trajectory"], kind)
    summary = run_sweep(sp, backend, workers, scheduler, progress,
                        retry_failed=retry_failed, runner=runner, label="robustness",
                        unit="run")  # a plant in a configuration
    rows = _read_rows(sp)
    pct = percentiles(rows)
    torn = tornado(rows) if rs.oat > 0 else []
    samples_csv = write_csv_atomic(rs.out / "results.csv", rows)
    pct_csv = write_csv_atomic(rs.out / "percentiles.csv", pct)
    torn_csv = write_csv_atomic(rs.out / "tornado.csv", torn)
    box, tor = _plots(rows, torn, rs.oat, rs.out)
    times = [float(r["wall_time"]) for r in rows if r.get("wall_time") not in (None, "")]
    info = {"samples": rs.samples, "seed": rs.seed, "oat": rs.oat,
            "perturbations": [dataclasses.asdict(p) for p in rs.perturbations],
            "configs": list(dict.fromkeys(r["config"] for r in rows)),
            "runs": {"done": sum(r["status"] == "done" for r in rows),
                     "failed": sum(r["status"] == "failed" for r in rows),
                     "total": len(sp.cases)},
            "run_wall_time_median": statistics.median(times) if times else None,
            "percentiles": pct, "tornado": torn,
            "most_sensitive": {}, "versions": versions()}
    result = RobustnessResult(summary, samples_csv, pct_csv, torn_csv,
                              rs.out / "summary.json", box, tor, pct, torn)
    info["most_sensitive"] = result.most_sensitive()
    write_text_atomic(result.summary_json, to_json(info, indent=1, default=str))
    return result

"""Strict JSON records (RFC 8259): a value that is not finite is written as a string
that jq or JavaScript read, and read back as the float."""
import json
import math

import numpy as np
import pytest

from lambda_exu.experiments.sweep import run_sweep
from lambda_exu.models.parameters import ManipulatorParameters
from lambda_exu.storage import from_json, load_npz, save_npz_atomic, to_json


def strict(text: str):
    """json.loads refusing Python's Infinity and NaN, as other readers do."""
    def refuse(name):
        raise ValueError(f"{name} is not JSON")
    return json.loads(text, parse_constant=refuse)


def test_non_finite_floats_are_strings_and_read_back():
    obj = {"a": math.inf, "b": [-math.inf, 1.5, None, "line-0.5"], "c": (np.float64(np.nan),),
           "d": {"e": True, "f": 3}}
    text = to_json(obj)
    assert strict(text) == {"a": "inf", "b": ["-inf", 1.5, None, "line-0.5"], "c": ["nan"],
                            "d": {"e": True, "f": 3}}
    back = from_json(text)
    assert back["a"] == math.inf and back["b"][0] == -math.inf and math.isnan(back["c"][0])
    assert back["b"][1:] == [1.5, None, "line-0.5"] and back["d"] == {"e": True, "f": 3}
    # what 0.8.0 and before wrote
    assert from_json('{"a": Infinity, "b": NaN}')["a"] == math.inf
    with pytest.raises(json.JSONDecodeError):
        from_json("{'a': 1}")
    # a string that would come back as a float is refused, not silently turned
    with pytest.raises(ValueError, match="the string 'nan' in a record would be read back"):
        to_json({"trajectory": "nan"})


def test_npz_meta_and_parameters_round_trip(tmp_path):
    path = save_npz_atomic(tmp_path / "r.npz", {"x": np.zeros(2)}, {"bound": math.inf})
    assert load_npz(path)[1] == {"bound": math.inf}
    p = ManipulatorParameters()
    assert ManipulatorParameters.from_json(p.to_json(indent=1)) == p


def test_a_sweep_case_with_inf_is_strict_json_and_found_again(tmp_path, monkeypatch):
    """An EE case with the refresh trigger off (refresh_nis = inf, as in
    examples/sweep_estimator_refresh.toml) writes a case record other tools read, and
    a rerun finds it finished."""
    monkeypatch.setenv("LAMBDA_EXU_CACHE", str(tmp_path / "cache"))
    spec = {"sweep": {"out": str(tmp_path / "sw")},
            "base": {"case": 1, "trajectory": "line-0.5", "feedback": "observe",
                     "t_end": 2.0},
            "grid": {"estimator.refresh_nis": [math.inf]}}
    first = run_sweep(spec, progress=False)
    (case,) = (tmp_path / "sw" / "cases").glob("*.json")
    rec = strict(case.read_text())
    assert rec["status"] == "done" and rec["settings"]["estimator.refresh_nis"] == "inf"
    again = run_sweep(spec, progress=False)
    assert (first.done, again.done, again.skipped) == (1, 0, 1)


def test_to_json_takes_json_dumps_keywords_but_stays_strict():
    """sort_keys, indent, ... reach json.dumps (as before 0.8.2's first version, which
    took indent alone); allow_nan would make the text non-strict and is refused."""
    assert to_json({"b": 1, "a": float("inf")}, sort_keys=True) == '{"a": "inf", "b": 1}'
    assert ManipulatorParameters().to_json(sort_keys=True).startswith('{"camera"')
    with pytest.raises(TypeError, match="allow_nan is not an option"):
        to_json({}, allow_nan=True)

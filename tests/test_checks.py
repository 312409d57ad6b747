"""Numpy numbers are numbers to every parameter and settings set: a grid built with
numpy is taken alike by all of them and stored as the Python numbers a user types
(which JSON writes and the sweep's keys hash); bools are not numbers."""
import dataclasses
import json

import numpy as np
import pytest

from lambda_exu import RunSettings
from lambda_exu.controllers.cascade import CascadeGains
from lambda_exu.controllers.ee_feedback import EEFeedbackDesign
from lambda_exu.estimation.filter import EstimatorSettings
from lambda_exu.exceptions import ParameterError
from lambda_exu.experiments.sweep import _hash, case_key, check_key, parse_spec
from lambda_exu.models import parameters

SETS = [getattr(parameters, name) for name in parameters.__all__
        if dataclasses.is_dataclass(getattr(parameters, name))
        and name != "ManipulatorParameters"] + [
    EstimatorSettings, EEFeedbackDesign, RunSettings]
NUMPY = {bool: np.bool_, int: np.int64, float: np.float64}


def _numpy_defaults(cls):
    """The set's scalar defaults as numpy scalars of their kind."""
    kw = {}
    for f in dataclasses.fields(cls):
        if f.default is dataclasses.MISSING:
            continue
        kind = type(f.default)
        if kind in NUMPY:
            kw[f.name] = NUMPY[kind](f.default)
        elif kind is tuple and all(type(v) is float for v in f.default):
            kw[f.name] = np.array(f.default)
    return kw


@pytest.mark.parametrize("cls", SETS, ids=lambda c: c.__name__)
def test_numpy_scalars_are_taken_and_stored_as_python_numbers(cls):
    kw = _numpy_defaults(cls)
    assert kw, f"{cls.__name__} has no numeric field to check"
    obj = cls(**kw)
    for name, value in kw.items():
        stored = getattr(obj, name)
        expected = tuple(value.tolist()) if isinstance(value, np.ndarray) else value.item()
        assert type(stored) is type(expected) and stored == expected, name
    json.dumps(dataclasses.asdict(obj))  # no numpy type left for JSON to refuse


def test_other_numpy_kinds_too():
    gains = CascadeGains(Pp=np.float32(18.5), Pv=np.int32(5), Iv=np.uint16(400))
    assert [type(v) for v in (gains.Pp, gains.Pv, gains.Iv)] == [float, int, int]
    assert (gains.Pp, gains.Pv, gains.Iv) == (18.5, 5, 400)


def test_a_narrow_float_is_the_decimal_it_stands_for():
    """float32(0.2) is 0.2 to the sets (not 0.20000000298...), so a float32 grid keys
    the cases of the same grid typed in TOML."""
    assert RunSettings(load=np.float32(0.2)) == RunSettings(load=0.2)
    with np.printoptions(legacy="1.13"):  # 6 digits in str(): not the conversion's
        assert RunSettings(load=np.float32(0.123456789)).load == 0.12345679
    assert EEFeedbackDesign(hold_band=np.float16(1e-4)).hold_band == 1e-4
    built = parse_spec({"grid": {"load": np.array([0.1, 0.2], dtype=np.float32)}})
    toml = parse_spec("[grid]\nload = [0.1, 0.2]\n")
    assert [_hash(c) for c in built.cases] == [_hash(c) for c in toml.cases]


def test_the_public_key_functions_take_numpy_values_too():
    """check_key and case_key called directly (not through parse_spec) take numpy
    values as the Python ones: a numpy bool is a boolean, a float32 keys as the
    decimal it stands for."""
    check_key("ee_design.engage_at_motion", np.True_)
    check_key("estimator.relinearise_max", np.int64(50))
    assert case_key({"load": np.float32(0.2)}) == case_key({"load": 0.2})
    assert case_key({"case": np.int64(2), "seed": np.int32(1)}) == case_key({"case": 2, "seed": 1})
    # 0-d arrays are scalars too (as parse_spec takes them)
    check_key("params.rails.stroke", np.array(0.2))
    check_key("ee_design.engage_at_motion", np.array(True))
    assert case_key({"load": np.array(0.2)}) == case_key({"load": 0.2})


@pytest.mark.parametrize("spec, message", [
    ("[grid]\nload = [[0.1, 0.2]]\n", r"load = \[0\.1, 0\.2\] must be a number, not list"),
    ("[[list]]\nseed = [1, 2]\n", r"seed = \[1, 2\] must be an integer, not list"),
    ('[grid]\n"params.rails.stroke" = [[0.1, 0.2]]\n', r"= \[0\.1, 0\.2\] must be a number")])
def test_a_list_where_a_number_belongs_is_shown_as_written(spec, message):
    """Settings' values were shown as tuples ("(0.1, 0.2) ... not tuple")."""
    with pytest.raises(ParameterError, match=message):
        parse_spec(spec)


def test_an_array_where_a_number_belongs_is_named_as_one():
    with pytest.raises(ParameterError, match=r"load = array\(\[0\.4\]\) must be a "
                                             r"number, not ndarray"):
        RunSettings(load=np.array([0.4]))
    assert RunSettings(curvature="lqr", x_max=np.array([1e-3, 1e-2])).x_max == (1e-3, 1e-2)


def test_bools_are_not_integers():
    with pytest.raises(ParameterError, match=r"relinearise = (np\.)?(True|bool_)"):
        EstimatorSettings(relinearise=np.bool_(True))
    with pytest.raises(ParameterError, match="must be a number, not bool"):
        EEFeedbackDesign(hold_band=True)


def test_a_spec_built_with_numpy_is_the_toml_spec():
    """A dict spec with a numpy grid (an array, numpy integers) gives the cases and
    keys of the same spec in TOML; before, hashing the case raised TypeError."""
    built = parse_spec({"grid": {"seed": list(np.arange(2)), "load": np.linspace(0, 0.2, 2)},
                        "sweep": {"workers": np.int64(2)}})
    toml = parse_spec("[grid]\nseed = [0, 1]\nload = [0.0, 0.2]\n[sweep]\nworkers = 2\n")
    assert built.cases == toml.cases and built.workers == toml.workers == 2
    assert [_hash(c) for c in built.cases] == [_hash(c) for c in toml.cases]


@pytest.mark.parametrize("kw, match", [
    ({"estimator": {"relinearise": 5}}, r"estimator must be EstimatorSettings \(e\.g\. "
                                        r"EstimatorSettings\(relinearise=5\)\), not dict"),
    ({"ee_design": {"hold_band": 1e-4}}, "ee_design must be EEFeedbackDesign .*not dict"),
    ({"plant": "stiff.json"}, "plant must be ManipulatorParameters .*not str"),
    # positional settings: a dict or a case number failed on .replace
    ({"settings": {"case": 1}}, r"settings must be RunSettings \(e\.g\. RunSettings\."
                                r"from_dict\(d\) or run_closed_loop\(\*\*d\)\), not dict"),
    ({"settings": 1}, "settings must be RunSettings .*not int")])
def test_a_set_of_the_wrong_type_is_named_before_the_run(kw, match):
    """A dict where a settings set is expected (a natural guess: sweep keys are dicts)
    is refused up front, naming the type; it used to fail inside the run with an
    AttributeError or 'unhashable type'."""
    from lambda_exu import run_closed_loop

    settings = kw.pop("settings", None)
    with pytest.raises(TypeError, match=match):
        run_closed_loop(settings, feedback="ee", **kw)


def test_a_whole_float_is_the_integer_choice():
    """case = 2.0 (TOML's float) is case 2, stored as the integer: it passed the choices'
    membership test (2.0 == 2) and was stored and recorded as the float 2.0; 2.5 is no
    case; numpy integers are taken."""
    assert type(RunSettings(case=2.0).case) is int and RunSettings(case=2.0).case == 2
    with pytest.raises(ParameterError, match=r"case = 2\.5; allowed: 1, 2, 3, 4"):
        RunSettings(case=2.5)
    assert type(RunSettings(case=np.int64(2)).case) is int
    assert len(parse_spec({"grid": {"case": [1.0, 2]}}).cases) == 2


@pytest.mark.parametrize("name", ["seed", "substeps"])
def test_every_integer_setting_takes_a_whole_float(name):
    """seed = 2.0 was refused ("must be an integer") while case = 2.0 was taken and a
    sweep keys both as integers; 2.5 stays refused."""
    value = RunSettings(**{name: 2.0})
    assert type(getattr(value, name)) is int and getattr(value, name) == 2
    with pytest.raises(ParameterError, match=rf"{name} = 2\.5 must be an integer"):
        RunSettings(**{name: 2.5})
    # beyond 2^53 a float stands for no one integer
    with pytest.raises(ParameterError, match=rf"{name} = 1e\+20 must be an integer"):
        RunSettings(**{name: 1e20})


def test_an_unbounded_range_reads_open():
    with pytest.raises(ParameterError, match=r"allowed range \[0, inf\)$"):
        RunSettings(seed=-1)


@pytest.mark.parametrize("cls", SETS + [parameters.ManipulatorParameters, CascadeGains],
                         ids=lambda c: c.__name__)
def test_a_misspelt_field_lists_the_allowed_ones(cls):
    name = dataclasses.fields(cls)[0].name
    with pytest.raises(TypeError, match=rf"^{cls.__name__}: unknown field\(s\) "
                       rf"\['{name}x'\]; allowed: \[.*'{name}'"):
        cls(**{name + "x": 1})
    # a TypeError that is not about a name is Python's own
    with pytest.raises(TypeError, match="positional argument"):
        cls(*range(len(dataclasses.fields(cls)) + 1))

"""Type predicates and conversions shared by the validation of the parameter and
settings sets: numpy scalars count as numbers everywhere (a grid built with numpy
must not be refused by one set and taken by another) and are stored as plain Python
numbers, which JSON writes and which hash like the literals a user types."""

from __future__ import annotations

import functools
import numbers
from dataclasses import fields
from typing import Any, TypeVar

import numpy as np

__all__ = ["is_int", "is_real", "named_fields", "plain", "plain_fields", "plain_scalar"]

_T = TypeVar("_T", bound=type)


def is_int(value: Any) -> bool:
    """Whether ``value`` is an integer, Python's or numpy's (not a bool)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def is_real(value: Any) -> bool:
    """Whether ``value`` is a real number, Python's or numpy's (not a bool)."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def plain(value: Any) -> Any:
    """``value`` as the sets hold it: numpy scalars as Python numbers and bools (a
    float32 or float16 as the shortest decimal that reads back as it), lists, tuples
    and numpy arrays as tuples of such (recursively); anything else unchanged."""
    if isinstance(value, np.ndarray):
        value = list(value) if value.ndim else value[()]
    if isinstance(value, (list, tuple)):
        return tuple(plain(v) for v in value)
    if type(value) in (bool, int, float):
        return value
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, np.floating) and value.dtype.itemsize < 8:
        # the decimal the narrow float stands for (float32(0.2) is 0.2, not
        # 0.20000000298...): the value a user typed, which keys a sweep's case alike
        return float(np.format_float_positional(value, unique=True))  # not print options
    if isinstance(value, numbers.Real):
        return float(value)
    return value


def plain_scalar(value: Any) -> Any:
    """:func:`plain` for a numpy scalar or 0-d array; anything else (a list, an array)
    as it is, so that the message refusing it shows what was written."""
    if isinstance(value, np.generic) or (isinstance(value, np.ndarray) and value.ndim == 0):
        return plain(value)
    return value


def plain_fields(obj: Any) -> None:
    """Replace the fields of the frozen dataclass ``obj`` by :func:`plain` values (the
    first step of its ``__post_init__``, before the validation)."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        new = plain(value)
        if new is not value:
            object.__setattr__(obj, f.name, new)


def named_fields(cls: _T) -> _T:
    """Class decorator (above ``@dataclass``): a misspelt keyword to the constructor
    raises a TypeError that lists the allowed fields, not only Python's "unexpected
    keyword argument". The names are checked only when the constructor fails, so a
    valid construction costs what it did."""
    init = cls.__init__

    @functools.wraps(init)
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        try:
            init(self, *args, **kwargs)
        except TypeError:
            allowed = [f.name for f in fields(cls) if f.init]
            unknown = sorted(set(kwargs) - set(allowed))
            if unknown:
                raise TypeError(f"{cls.__name__}: unknown field(s) {unknown}; "
                                f"allowed: {sorted(allowed)}") from None
            raise

    cls.__init__ = __init__
    return cls

"""The controller cases of Table 1 of the paper."""

from __future__ import annotations

from dataclasses import dataclass

from .._checks import is_int, named_fields, plain_fields
from ..exceptions import ParameterError
from .cascade import CascadeGains

__all__ = ['ControlCase', 'CASES', 'get_case']


@named_fields
@dataclass(frozen=True)
class ControlCase:
    """A drive-control configuration.

    Attributes
    ----------
    number : int
    gain_scheduling : bool
        Schedule Pp and Iv over s1 + s2.
    friction_compensation : bool
        Add the identified Stribeck model to the current command.
    gains : CascadeGains
        Nominal gains (Ppn [1/s], Pvn [A s/m], Ivn [A/m]).
    feedforward : str
        ``"elastic"`` or ``"rigid"``.
    """

    number: int
    gain_scheduling: bool
    friction_compensation: bool
    gains: CascadeGains
    feedforward: str

    def __post_init__(self) -> None:
        plain_fields(self)
        if self.feedforward not in ("elastic", "rigid"):
            raise ParameterError(f"feedforward = {self.feedforward!r}; allowed: 'elastic', "
                                 "'rigid'")
        # a dict of gains ran until the cascade asked it for .Pv
        if not is_int(self.number):
            raise TypeError(f"ControlCase.number = {self.number!r} must be an integer")
        for name in ("gain_scheduling", "friction_compensation"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"ControlCase.{name} = {getattr(self, name)!r} must be a "
                                "bool")
        if not isinstance(self.gains, CascadeGains):
            raise TypeError(f"ControlCase.gains must be CascadeGains (e.g. CascadeGains("
                            f"Pp=18.33, Pv=5.0, Iv=400.0)), not {type(self.gains).__name__}")


_WELL_TUNED = CascadeGains(Pp=18.33, Pv=5.0, Iv=400.0)
CASES = {
    1: ControlCase(1, True, True, _WELL_TUNED, "elastic"),
    2: ControlCase(2, False, False, _WELL_TUNED, "elastic"),
    3: ControlCase(3, False, False, CascadeGains(Pp=10.0, Pv=3.0, Iv=10.0), "elastic"),
    4: ControlCase(4, True, True, _WELL_TUNED, "rigid"),
}


def get_case(case: int | ControlCase) -> ControlCase:
    """A Table 1 case by number (1-4), or a custom :class:`ControlCase` unchanged."""
    if isinstance(case, ControlCase):
        return case
    if case not in CASES:
        raise ParameterError(f"case = {case!r}; allowed: 1, 2, 3, 4 (Table 1) or a "
                             "ControlCase")
    return CASES[case]

"""The compiled Exudyn module the toolkit runs on, chosen once per process.

Exudyn ships two compiled modules with the same interface: ``exudynCPP`` (range checks
on every vector and matrix access) and ``exudynCPPfast`` (no range checks, AVX2).
The fast one runs the closed loop about 1.2x faster (``benchmarks/bench_step.py``) and
is the default where the CPU has AVX2; Exudyn itself falls back to the normal one
elsewhere. A range check that fails is an error message instead of a crash or a wrong
number, so for debugging choose the normal module with the environment variable

    LAMBDA_EXU_EXUDYN=normal   (or ``fast``, the default)

It is read here, once, before the first ``import exudyn`` of the process; Exudyn cannot
switch modules afterwards. If ``exudyn`` was imported before the toolkit, or the script
set ``sys.exudynFast`` itself, that choice stands. Exudyn prints a line when it loads
the fast module; that line is dropped so that ``--json`` output stays valid JSON, and
anything else it prints on import goes to stderr.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys

from .exceptions import ParameterError

__all__ = ["ENVIRONMENT_VARIABLE", "MODULES", "exu", "loaded_module"]

#: environment variable that chooses the compiled module
ENVIRONMENT_VARIABLE = "LAMBDA_EXU_EXUDYN"
#: allowed values of the variable; the first is the default
MODULES = ("fast", "normal")
_FAST_NOTE = "Imported exudyn fast version without range checks"


def _requested() -> str:
    value = os.environ.get(ENVIRONMENT_VARIABLE, "").strip().lower() or MODULES[0]
    if value not in MODULES:
        raise ParameterError(f"{ENVIRONMENT_VARIABLE} = {value!r}; allowed: "
                             + ", ".join(repr(m) for m in MODULES))
    return value


def _import_exudyn():
    if "exudyn" in sys.modules or hasattr(sys, "exudynFast"):
        import exudyn  # the process (or the script) has chosen already

        return exudyn
    sys.exudynFast = _requested() == "fast"
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            import exudyn
    finally:
        del sys.exudynFast  # read by Exudyn's import only; leave no switch behind
    rest = [line for line in printed.getvalue().splitlines() if line != _FAST_NOTE]
    if rest:
        print("\n".join(rest), file=sys.stderr)
    return exudyn


exu = _import_exudyn()


def loaded_module() -> str:
    """``"fast"`` or ``"normal"``: the compiled module this process runs on."""
    return "fast" if getattr(exu, "_compiledModuleName", "") == "exudynCPPfast" \
        else "normal"

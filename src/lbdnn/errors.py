"""Errors lbdnn raises for a user's mistake or a runtime fault, each with a precise message."""
from __future__ import annotations

import math
import numbers

import numpy as np


class LbdnnError(Exception):
    """Base class of every lbdnn error."""


class SettingsError(LbdnnError, ValueError):
    """Invalid settings; the message names the field and the rule."""

    def __init__(self, field: str, message: str):
        self.field, self.message = field, message
        super().__init__(f"{field}: {message}")

    def __reduce__(self):   # back from a sweep's worker process as itself (the default passes one argument)
        return type(self), (self.field, self.message)


class InputError(LbdnnError, ValueError):
    """A file or folder named on the command line is missing or is not one lbdnn wrote; the message says which."""


class MeasurementError(LbdnnError, ValueError):
    """A measurement passed to ``step()`` has the wrong shape or is not finite."""


class ControllerError(LbdnnError, ArithmeticError):
    """A controller's computation failed on its input (e.g. an absurd time step); names the step and the time."""


class SingularInputMatrixError(LbdnnError, ArithmeticError):
    """``g`` is singular or too ill-conditioned to invert at time ``t``."""

    def __init__(self, t: float, cond: float):
        self.t = t
        self.cond = cond
        super().__init__(f"t = {t:g} s: input matrix g is singular or ill-conditioned (condition number {cond:.3g})")

    def __reduce__(self):
        return type(self), (self.t, self.cond)


class DivergenceError(LbdnnError, ArithmeticError):
    """The simulation left its allowed region; names the time and the quantity (``rule`` says how it left:
    by default it exceeds ``bound``)."""

    def __init__(self, t: float, quantity: str, value: float, bound: float, rule: str = "exceeds the bound"):
        self.t = t
        self.quantity = quantity
        self.value = value
        self.bound = bound
        self.rule = rule
        super().__init__(f"simulation diverged at t = {t:g} s: {quantity} = {value:.3g} {rule} {bound:.3g}")

    def __reduce__(self):
        return type(self), (self.t, self.quantity, self.value, self.bound, self.rule)


def check_number(field: str, value, allow_zero: bool = False, allow_inf: bool = False) -> float:
    """``value`` as a float if it is a number > 0 (≥ 0 with ``allow_zero``), finite (or +inf with
    ``allow_inf``), else a :class:`SettingsError` naming ``field`` — the one rule behind every positive setting
    and argument.  Python and numpy numbers and 0-d arrays are numbers; ``bool`` is not."""
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SettingsError(field, f"must be a number, got {type(value).__name__} {value!r}")
    try:
        finite = math.isfinite(value) or (allow_inf and value == math.inf)
    except OverflowError:       # an int too large for a float
        finite = False
    if not ((value >= 0 if allow_zero else value > 0) and finite):
        raise SettingsError(field, f"must be {'≥ 0' if allow_zero else '> 0'} and {'not NaN' if allow_inf else 'finite'}, "
                            f"got {value!r}")
    return float(value)


def number_rule(field: str, allow_zero: bool = False, allow_inf: bool = False):
    """:func:`check_number` as a rule of a watched attribute (:func:`lbdnn.watch.watched`) named ``field``."""
    return lambda obj, value: check_number(field, value, allow_zero, allow_inf)


def check_integer(field: str, value, minimum: int) -> int:
    """``value`` as an int if it is an integer ≥ ``minimum``, else a :class:`SettingsError` naming ``field``."""
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise SettingsError(field, f"must be an integer ≥ {minimum}, got {type(value).__name__} {value!r}")
    return int(value)


#: what an array of these numpy kinds holds instead of real numbers, which numpy would convert silently: drop
#: an imaginary part, read True as 1, parse "0.1"
_NOT_NUMBERS = {"c": "complex numbers", "b": "booleans", "U": "strings", "S": "strings", "V": "records"}


def not_numbers(a: np.ndarray) -> str | None:
    """What ``a`` holds instead of real numbers (``"complex numbers"``, ``"booleans"``, ``"strings"``,
    ``"records"``), or ``None`` for numbers — the one rule behind :func:`check_array` and a controller's
    measurement check."""
    return _NOT_NUMBERS.get(a.dtype.kind)


def check_array(field: str, value, shape: tuple, finite: bool = True) -> np.ndarray | None:
    """``value`` (``None`` passes) as a C-contiguous float array of ``shape`` (``None``: any length ≥ 1), finite
    where ``finite`` — or a :class:`SettingsError` naming ``field``: the rule for every array an API takes
    (the compiled kernels do not check their indices).  A float64 C-contiguous array of the right shape is
    returned as it is (the per-step paths pass those: a microsecond)."""
    if value is None:
        return None
    if type(value) is np.ndarray and value.dtype == np.float64 and value.flags.c_contiguous:
        a = value
    else:
        try:
            a = np.asarray(value)
            what = not_numbers(a)
            if what == "complex numbers":
                raise SettingsError(field, f"must be real numbers, got a complex array of shape {a.shape}")
            if what is not None:
                raise SettingsError(field, f"must be numbers, got {what} of shape {a.shape}")
            a = np.ascontiguousarray(a, dtype=float) if a.ndim else a.astype(float)   # (a 0-d array stays 0-d)
        except (TypeError, ValueError, OverflowError) as exc:
            if isinstance(exc, SettingsError):
                raise
            raise SettingsError(field, f"must be an array of shape {_shape_text(shape)} of numbers: {exc}") from None
    if a.ndim != len(shape) or a.size == 0 or any(d is not None and d != e for d, e in zip(shape, a.shape)):
        raise SettingsError(field, f"must have shape {_shape_text(shape)}, got {a.shape}")
    if finite and not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise SettingsError(field, f"must be finite, got {a[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    return a


def _shape_text(shape: tuple) -> str:
    return "(" + ", ".join("N" if d is None else str(d) for d in shape) + (",)" if len(shape) == 1 else ")")

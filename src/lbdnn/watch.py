"""Attributes whose writes a compiled controller must notice, and one process-wide count of those writes.

A controller's compiled step (:mod:`lbdnn.controllers.feedback`) caches the arguments it was made from
— the model's traces, θ̂, Γ's storage, the network — and reads its gains at every sample, so that a gain
changed between samples takes effect at the next.  Comparing those twenty-odd attributes one by one took
≈ 2 µs of a 20 µs ``step()``.  Instead each of them is a :func:`watched` attribute: reading it costs
little more than a plain attribute (a C-level getter), writing it increments :data:`writes`, and the step
compares that one number with the value it saw when it last checked.  (:func:`slot`: the counters that
the step and the Python objects share, as views of the step's state arrays.)
"""
from __future__ import annotations

import operator

#: writes of watched attributes so far, on every object of the process (a one-element list: mutable)
writes = [0]


def changed() -> None:
    """Count a write that does not go through a :func:`watched` attribute (a trace set in ``__dict__``)."""
    writes[0] += 1


def store(obj, **values) -> None:
    """Set watched attributes of ``obj`` past their rules, as one counted write: for what the object sets itself
    (θ̂(0) at a reset, a radius derived from θ̄), which its rule for writes from outside must not refuse."""
    for name, value in values.items():
        setattr(obj, "_w_" + name, value)
    writes[0] += 1


def watched(name: str, doc: str | None = None, rule=None) -> property:
    """A property for the attribute ``name`` of a class body (``alpha1 = watched("alpha1")``): the value
    lives in the instance's ``_w_<name>`` and is read at C speed; every write counts in :data:`writes`.
    (A class attribute ``_w_<name>`` is what an instance reads before its first write.)  ``rule(obj,
    value)``, where given, checks each value written and returns what is stored: a gain changed between two
    samples meets the rule it met when it was built (the compiled step reads it unchecked)."""
    field = "_w_" + name

    def set_(self, value):
        setattr(self, field, value if rule is None else rule(self, value))
        writes[0] += 1

    return property(operator.attrgetter(field), set_, None, doc)


def slot(array: str, index: int, kind, doc: str | None = None) -> property:
    """A property over element ``index`` of the instance's array attribute ``array``, read as ``kind``: a
    counter a compiled step writes in place, once that array is a view of the step's state (``bind``)."""
    def get(self):
        return kind(getattr(self, array)[index])

    def set_(self, value):
        getattr(self, array)[index] = value

    return property(get, set_, None, doc)


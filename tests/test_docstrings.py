"""Every parameter of the public API is documented, in the manner of python-control's docstrings_test.py.

"Public" is what a user builds a loop from: the networks, plants, references, controllers and the
simulator (``lbdnn.__all__``, ``lbdnn.plants.__all__``, ``lbdnn.controllers.__all__``, the references and
the simulator), with the public methods of their classes.  Each parameter's name must appear as a word
in the docstring (of the class, for its constructor); docstrings inherited from a base class count.
"""
import dataclasses
import inspect
import re

import pytest

import lbdnn
import lbdnn.controllers
import lbdnn.network_resnet
import lbdnn.plants
import lbdnn.references
import lbdnn.simulator

NAMESPACES = [(lbdnn, lbdnn.__all__), (lbdnn.plants, lbdnn.plants.__all__),
              (lbdnn.controllers, lbdnn.controllers.__all__), (lbdnn.network_resnet, ["ResNet"]),
              (lbdnn.references, ["Reference", "TwoLinkReference", "ConstantReference"]),
              (lbdnn.simulator, ["simulate", "SimulationOptions", "FeedbackSchedule"])]


def _callables():
    objs = {}
    for mod, names in NAMESPACES:
        for name in names:
            obj = getattr(mod, name)
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and obj.__module__.startswith("lbdnn"):
                objs[f"{obj.__module__}.{obj.__qualname__}"] = obj
    out = []
    for qual, obj in sorted(objs.items()):
        if inspect.isfunction(obj):
            out.append((qual, obj, inspect.getdoc(obj)))
            continue
        if not dataclasses.is_dataclass(obj):      # a dataclass documents its fields instead
            out.append((qual, obj, inspect.getdoc(obj)))
        for name, member in vars(obj).items():
            if inspect.isfunction(member) and (not name.startswith("_") or name == "__call__"):
                out.append((f"{qual}.{name}", member, inspect.getdoc(member)))
    return out


CALLABLES = _callables()


def test_the_public_api_is_found():
    names = {q for q, _, _ in CALLABLES}
    assert {"lbdnn.simulator.simulate", "lbdnn.controllers.feedback.composite_controller",
            "lbdnn.network.MLP.forward_and_jacobian", "lbdnn.plants.base.Plant.fg"} <= names


@pytest.mark.parametrize("qual,obj,doc", CALLABLES, ids=[q for q, _, _ in CALLABLES])
def test_every_parameter_is_documented(qual, obj, doc):
    if inspect.isclass(obj) and not inspect.isfunction(getattr(obj, "__init__", None)):
        return                                  # a builtin constructor: nothing of ours
    params = inspect.signature(obj).parameters
    names = [n for n, p in params.items() if n not in ("self", "cls")
             and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    if not names:
        return
    assert doc, f"{qual} has parameters {names} and no docstring"
    missing = [n for n in names if not re.search(rf"(?<![\w.]){re.escape(n)}(?!\w)", doc)]
    assert not missing, f"{qual}: parameters not named in the docstring: {missing}"

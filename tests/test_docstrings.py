"""Every parameter of the public API is documented, in the manner of python-control's docstrings_test.py.

"Public" is what a user reaches: the objects ``import lbdnn`` exposes (``lbdnn.__all__``), those of
``lbdnn.plants``, ``lbdnn.controllers`` and ``lbdnn.experiments`` (their ``__all__``), the references, the
simulator, the ResNet and the registry modules, with the public methods of their classes.  Each
parameter's name must appear as a word in the docstring (of the class, for its constructor); docstrings
inherited from a base class count; a settings dataclass documents its fields one docstring per field
instead (test_docs.py).
"""
import dataclasses
import inspect
import re

import pytest

import lbdnn
import lbdnn.architectures
import lbdnn.controllers
import lbdnn.experiments
import lbdnn.methods
import lbdnn.network_resnet
import lbdnn.plants
import lbdnn.references
import lbdnn.simulator
import lbdnn.sweep

NAMESPACES = [(lbdnn, lbdnn.__all__), (lbdnn.plants, lbdnn.plants.__all__),
              (lbdnn.controllers, lbdnn.controllers.__all__), (lbdnn.experiments, lbdnn.experiments.__all__),
              (lbdnn.network_resnet, ["ResNet"]),
              (lbdnn.references, ["Reference", "TwoLinkReference", "ConstantReference"]),
              (lbdnn.simulator, ["simulate", "SimulationOptions", "FeedbackSchedule"]),
              (lbdnn.methods, [n for n in vars(lbdnn.methods) if not n.startswith("_")]),
              (lbdnn.architectures, [n for n in vars(lbdnn.architectures) if not n.startswith("_")]),
              (lbdnn.sweep, ["run_sweep"])]


def _callables():
    objs = {}
    for mod, names in NAMESPACES:
        for name in names:
            obj = getattr(mod, name)
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and obj.__module__.startswith("lbdnn"):
                objs[f"{obj.__module__}.{obj.__qualname__}"] = obj
    out, seen = [], set()
    for qual, obj in sorted(objs.items()):
        if inspect.isfunction(obj):
            out.append((qual, obj, inspect.getdoc(obj)))
            continue
        if not dataclasses.is_dataclass(obj):      # a dataclass documents its fields instead
            out.append((qual, obj, inspect.getdoc(obj)))
        for cls in obj.__mro__:       # inherited methods too, named by the lbdnn class that defines them
            if not cls.__module__.startswith("lbdnn"):
                continue
            for name, member in vars(cls).items():
                where = f"{cls.__module__}.{cls.__qualname__}.{name}"
                if (inspect.isfunction(member) and (not name.startswith("_") or name == "__call__")
                        and where not in seen):
                    seen.add(where)
                    out.append((where, member, inspect.getdoc(member)))
    return out


CALLABLES = _callables()


def test_the_public_api_is_found():
    names = {q for q, _, _ in CALLABLES}
    assert {"lbdnn.simulator.simulate", "lbdnn.controllers.feedback.composite_controller",
            "lbdnn.network.CompiledNetwork.forward_and_jacobian", "lbdnn.plants.base.Plant.fg",
            "lbdnn.methods.register_method", "lbdnn.experiments.registry.register_experiment"} <= names
    assert len(CALLABLES) > 60


@pytest.mark.parametrize("qual,obj,doc", CALLABLES, ids=[q for q, _, _ in CALLABLES])
def test_every_parameter_is_documented(qual, obj, doc):
    if inspect.isclass(obj) and not inspect.isfunction(getattr(obj, "__init__", None)):
        return                                  # a builtin constructor (an exception class): nothing of ours
    params = inspect.signature(obj).parameters
    names = [n for n, p in params.items() if n not in ("self", "cls")
             and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    if not names:
        return
    assert doc, f"{qual} has parameters {names} and no docstring"
    missing = [n for n in names if not re.search(rf"(?<![\w.]){re.escape(n)}(?!\w)", doc)]
    assert not missing, f"{qual}: parameters not named in the docstring: {missing}"

"""The network registry: the architectures ``network.architecture`` may name, in one place.

Each entry maps a name to a factory ``factory(input_size, output_size, hidden_layers, neurons,
activation) -> Network`` (the constructors of :class:`~lbdnn.network.MLP` and
:class:`~lbdnn.network_resnet.ResNet` have that signature).  Adding an architecture is one
:func:`register_network` call (docs/architecture.md).
"""
from __future__ import annotations

from typing import Callable

from .network import MLP
from .network_resnet import ResNet
from .registries import add, did_you_mean

#: architecture name → factory.
NETWORKS: dict[str, Callable] = {"mlp": MLP, "resnet": ResNet}


def register_network(name: str, factory: Callable, replace: bool = False) -> Callable:
    """Add ``factory`` to :data:`NETWORKS` under ``name`` (``replace=True`` to redefine a name); returns it."""
    if not (isinstance(name, str) and name):
        raise ValueError(f"a network's name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise TypeError(f"register_network takes a callable factory, got {type(factory).__name__}")
    return add(NETWORKS, name, factory, "a network", replace)


def network_names() -> tuple[str, ...]:
    """The registered architecture names."""
    return tuple(NETWORKS)


def unknown_network(name) -> str:
    """The message for an unregistered architecture ``name``: the valid ones, and the closest."""
    return f"must be one of {list(NETWORKS)}, got {name!r}" + did_you_mean(name, NETWORKS)

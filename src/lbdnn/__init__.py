"""lbdnn — composite adaptive Lyapunov-based deep neural network control.

Simultaneous online system identification and control: a DNN whose weights,
all layers, adapt from the tracking error and a prediction error built from a
state-derivative observer, with a least-squares gain and a bounded forgetting
factor.

The names below are the user's: networks, plants, references, the controller
factories, :func:`simulate` and its results, the settings, the registries of
experiments and methods, and running an experiment (docs/architecture.md).
"""
from ._version import __version__
from .architectures import register_network
from .config import ExperimentConfig, apply_overrides
from .controllers import (Controller, LbDNNController, ObserverBasedController, PDController,
                          composite_controller, tracking_controller)
from .errors import LbdnnError, SettingsError
from .experiments import (Experiment, from_dict, get_experiment, load_toml, preset, register_experiment,
                          run_experiment, with_overrides)
from .methods import Method, get_method, register_method
from .network import MLP, Network
from .network_resnet import ResNet
from .plants import UUV, Plant, TwoLink
from .references import ConstantReference, HelixReference, Reference, TwoLinkReference
from .results import SimulationResult
from .simulator import FeedbackSchedule, SimulationOptions, simulate

__all__ = [
    "__version__",
    # networks, plants, references
    "MLP", "Network", "ResNet", "register_network", "Plant", "TwoLink", "UUV", "Reference", "TwoLinkReference", "HelixReference",
    "ConstantReference",
    # controllers and simulation
    "Controller", "PDController", "LbDNNController", "ObserverBasedController", "composite_controller",
    "tracking_controller", "simulate", "SimulationOptions", "FeedbackSchedule", "SimulationResult",
    # settings, registries, experiments
    "ExperimentConfig", "apply_overrides", "with_overrides", "preset", "load_toml", "from_dict", "run_experiment", "Experiment",
    "get_experiment", "register_experiment", "Method", "get_method", "register_method",
    # errors
    "LbdnnError", "SettingsError",
]

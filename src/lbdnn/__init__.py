"""lbdnn — composite adaptive Lyapunov-based deep neural network control.

Simultaneous online system identification and control: a DNN whose weights,
all layers, adapt from the tracking error and a prediction error built from a
state-derivative observer, with a least-squares gain and a bounded forgetting
factor.
"""
__version__ = "0.1.0"

from .network import MLP, Network  # noqa: E402
from . import plants  # noqa: E402

__all__ = ["MLP", "Network", "plants", "__version__"]

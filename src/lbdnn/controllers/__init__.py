"""Controllers: each holds its own state and exposes ``step(t, measurement) -> u``."""
from .base import Controller, apply_g_pinv
from .feedback import (FeedbackController, LbDNNController, ObserverBasedController, PDController,
                       composite_controller, tracking_controller)

__all__ = ["Controller", "FeedbackController", "LbDNNController", "ObserverBasedController", "PDController",
           "apply_g_pinv", "composite_controller", "tracking_controller"]

"""Controllers: each holds its own state and exposes ``step(t, measurement) -> u``."""
from .base import Controller, apply_g_pinv
from .feedback import (FeedbackController, LbDNNController, ObserverBasedController, composite_controller,
                       tracking_controller)

PDController = FeedbackController

__all__ = ["Controller", "FeedbackController", "LbDNNController", "ObserverBasedController", "PDController",
           "apply_g_pinv", "composite_controller", "tracking_controller"]

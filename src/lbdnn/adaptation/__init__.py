"""Adaptation laws: the observer, Γ, projection, the composite and tracking laws."""
from .composite import CompositeAdaptation
from .least_squares import LeastSquaresGain
from .observer import StateDerivativeObserver
from .projection import BallProjection
from .tracking import TrackingAdaptation

__all__ = ["BallProjection", "CompositeAdaptation", "LeastSquaresGain", "StateDerivativeObserver",
           "TrackingAdaptation"]

"""Plants: ``ẍ = f(x, ẋ) + g(x, ẋ) u``."""
from .base import Plant
from .two_link import TwoLink, TwoLinkParams
from .urdf import URDFArm
from .uuv import UUV, UUVParams

__all__ = ["Plant", "TwoLink", "TwoLinkParams", "URDFArm", "UUV", "UUVParams"]

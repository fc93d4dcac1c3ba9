"""RGB-D sequence loaders: one module per format, all yielding :class:`RGBDFrame`."""

from gs3lam.datasets.base import RGBDFrame, RGBDSequence

__all__ = ["RGBDFrame", "RGBDSequence"]

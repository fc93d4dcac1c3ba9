"""Differentiable Gaussian rasterizer: public API, native stages and reference."""

from gs3lam.rasterizer.api import RasterOutput, rasterize

__all__ = ["RasterOutput", "rasterize"]

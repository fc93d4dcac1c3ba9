"""gs3lam: GS3LAM semantic Gaussian-splatting RGB-D SLAM with a native rasterizer.

``gs3lam.rasterize`` renders colour, N-channel features, depth and alpha of 3D
Gaussians, differentiable with respect to every Gaussian parameter and the
camera pose, on CPU (OpenMP) or CUDA.
"""

from gs3lam._version import __version__
from gs3lam.rasterizer import RasterOutput, rasterize

__all__ = ["RasterOutput", "__version__", "rasterize"]

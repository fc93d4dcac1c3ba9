"""Stand-ins for the peers' Python modules, with the call signatures and conventions of the
real ones (SplaTAM's diff_gaussian_rasterization, gsplat 1.x), rendering with gs3lam after
undoing each peer's conventions. A conversion error in gs3lam.bench.peers therefore gives a
different image, which the benchmark's image check must catch.

Install one with ``monkeypatch.setitem(sys.modules, "gsplat", fake_gsplat_module())``.
"""

from __future__ import annotations

import types
from typing import NamedTuple

import torch

import gs3lam

INRIA_NEAR_CULL = 0.2  # the Inria kernel drops z <= 0.2


class GaussianRasterizationSettings(NamedTuple):
    """The fields of the Inria settings as the version SplaTAM uses has them."""

    image_height: int
    image_width: int
    tanfovx: float
    tanfovy: float
    bg: torch.Tensor
    scale_modifier: float
    viewmatrix: torch.Tensor
    projmatrix: torch.Tensor
    sh_degree: int
    campos: torch.Tensor
    prefiltered: bool


class GaussianRasterizer(torch.nn.Module):
    calls = 0  # class-wide count of forward calls

    def __init__(self, raster_settings):
        super().__init__()
        self.raster_settings = raster_settings

    def forward(
        self,
        means3D,
        means2D,
        opacities,
        shs=None,
        colors_precomp=None,
        scales=None,
        rotations=None,
        cov3D_precomp=None,
    ):
        GaussianRasterizer.calls += 1
        st = self.raster_settings
        n = means3D.shape[0]
        assert shs is None and cov3D_precomp is None, "SplaTAM passes colours and scales"
        assert means2D.shape == (n, 3) and opacities.shape == (n, 1)
        assert scales.shape == (n, 3) and rotations.shape == (n, 4)
        assert colors_precomp.shape == (n, 3)
        # The kernel reads rotations as they come: they must already be unit quaternions.
        assert torch.allclose(rotations.norm(dim=1), torch.ones(n), atol=1e-4)
        width, height = st.image_width, st.image_height
        # The kernel reads each matrix's 16 floats column-major, i.e. uses the transpose of
        # the stored tensor: w2c for the view, P @ w2c for the full projection.
        w2c = st.viewmatrix[0].T
        proj = st.projmatrix[0].T @ torch.linalg.inv(w2c)  # P, OpenGL-style
        last_row = torch.tensor([0.0, 0.0, 1.0, 0.0])
        if not (
            torch.allclose(proj[3], last_row, atol=1e-5)
            and proj[0, 1] == 0
            and proj[1, 0] == 0
            and abs(float(proj[0, 3])) < 1e-5
        ):
            raise ValueError("projmatrix is not viewmatrix @ a transposed pinhole projection")
        fx, fy = proj[0, 0] * width / 2, proj[1, 1] * height / 2
        # The covariance uses the focal length from tanfov, the mean the projection matrix.
        assert abs(float(fx) - width / (2 * st.tanfovx)) < 1e-3 * float(fx)
        assert abs(float(fy) - height / (2 * st.tanfovy)) < 1e-3 * float(fy)
        # ndc2Pix: pixel = fx x / z + cx_peer - 0.5 with pixel u centred at u, as in gs3lam.
        cx = (proj[0, 2] * width + width) / 2 - 0.5
        cy = (proj[1, 2] * height + height) / 2 - 0.5
        K = torch.stack(
            [
                torch.stack([fx, fx * 0, cx]),
                torch.stack([fy * 0, fy, cy]),
                torch.tensor([0.0, 0.0, 1.0]),
            ]
        )
        out = gs3lam.rasterize(
            means3D,
            rotations,
            scales * st.scale_modifier,
            opacities[:, 0],
            colors_precomp,
            w2c.contiguous(),
            K,
            width,
            height,
            background=st.bg,
            near=INRIA_NEAR_CULL,
        )
        return out.color.permute(2, 0, 1), out.radii, out.depth.permute(2, 0, 1)


def fake_inria_module() -> types.ModuleType:
    module = types.ModuleType("diff_gaussian_rasterization")
    module.GaussianRasterizationSettings = GaussianRasterizationSettings
    module.GaussianRasterizer = GaussianRasterizer
    return module


def rasterization(
    means,
    quats,
    scales,
    opacities,
    colors,
    viewmats,
    Ks,
    width,
    height,
    near_plane=0.01,
    far_plane=1e10,
    radius_clip=0.0,
    eps2d=0.3,
    sh_degree=None,
    packed=True,
    tile_size=16,
    backgrounds=None,
    render_mode="RGB",
    sparse_grad=False,
    absgrad=False,
    rasterize_mode="classic",
    channel_chunk=32,
    distributed=False,
    camera_model="pinhole",
    segmented=False,
    covars=None,
):
    """gsplat.rasterization's signature and shape checks (1.x, one camera)."""
    n = means.shape[0]
    assert quats.shape == (n, 4) and scales.shape == (n, 3) and opacities.shape == (n,)
    assert viewmats.shape == (1, 4, 4) and Ks.shape == (1, 3, 3) and colors.shape[0] == n
    assert render_mode in ("RGB", "D", "ED", "RGB+D", "RGB+ED")
    rasterization.calls += 1
    K = Ks[0].clone()
    K[0, 2] -= 0.5  # gsplat centres pixel u at u + 0.5; gs3lam at u
    K[1, 2] -= 0.5
    out = gs3lam.rasterize(
        means,
        quats,
        scales,
        opacities,
        colors[:, :3],
        viewmats[0],
        K,
        width,
        height,
        features=colors[:, 3:],
        near=near_plane,
        far=far_plane,
    )
    channels = torch.cat([out.color, out.features], dim=-1)
    if render_mode.endswith("ED"):
        depth = out.depth / out.alpha.clamp_min(1e-10)
    else:
        depth = out.depth
    if render_mode.startswith("RGB+"):
        channels = torch.cat([channels, depth], dim=-1)
    elif render_mode != "RGB":
        channels = depth
    return channels[None], out.alpha[None], {}


rasterization.calls = 0


def fake_gsplat_module() -> types.ModuleType:
    module = types.ModuleType("gsplat")
    module.rasterization = rasterization
    return module

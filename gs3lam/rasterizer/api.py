"""``gs3lam.rasterize``: the public entry point of the native rasterizer."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gs3lam.rasterizer import stages
from gs3lam.rasterizer._native import check_cuda_device
from gs3lam.rasterizer.function import RasterizeGaussians
from gs3lam.rasterizer.validation import check_camera, check_capacity, check_inputs


@dataclass(frozen=True)
class RasterOutput:
    """What one rasterization returns (H = height, W = width, C = feature channels).

    With w_i = alpha_i * T_i the blending weight of Gaussian i at a pixel (front to back,
    T_i the transmittance before it) and T the transmittance left after the last one:

    Attributes:
        color: [H, W, 3] float32, sum_i w_i c_i + T * background.
        features: [H, W, C] float32, sum_i w_i f_i (C = 0 when no features were given).
        depth: [H, W, 1] float32, sum_i w_i z_i with z_i the camera-space depth of the
            Gaussian's centre, in the units of ``means`` (not normalised: divide by
            ``alpha`` for the expected depth where alpha > 0).
        alpha: [H, W, 1] float32, sum_i w_i = 1 - T, in [0, 1).
        radii: [N] int32 screen-space radius in pixels (3 sigma of the dilated 2D
            covariance, rounded up), 0 where the Gaussian was culled. Not differentiable.
            On CUDA a view of the buffer the backward keeps (with 32 more bytes a Gaussian):
            clone it to hold it long after the call.
        intersections: the (tile, Gaussian) pairs the call had: an int, or after a call
            given ``max_intersections`` a 0-dim int64 tensor on its device (on CUDA,
            reading it waits for the call).
        status: 0, or after a call given ``max_intersections`` a 0-dim int32 tensor on
            its device, nonzero if the call failed (more intersections than that, or a
            non-finite input that a call without it would have raised ValueError for);
            such a call's float outputs are NaN. :meth:`raise_for_status` reads it.
    """

    color: torch.Tensor  # [H, W, 3] sum_i w_i c_i + T * background
    features: torch.Tensor  # [H, W, C] sum_i w_i f_i
    depth: torch.Tensor  # [H, W, 1] sum_i w_i z_i (divide by alpha for expected depth)
    alpha: torch.Tensor  # [H, W, 1] sum_i w_i = 1 - T
    radii: torch.Tensor  # [N] int32 screen radius in pixels, 0 where culled
    # None from the dense reference renderer, which has neither.
    intersections: int | torch.Tensor | None = None  # (tile, Gaussian) pairs
    status: int | torch.Tensor | None = None  # nonzero: a max_intersections call failed

    def raise_for_status(self) -> None:
        """Raises what a call given ``max_intersections`` could not: RuntimeError when
        it had more intersections, ValueError for a non-finite input. Waits for the GPU."""
        status = 0 if self.status is None else int(self.status)
        if status & stages.OVERFLOW:
            raise RuntimeError(
                f"the call had {int(self.intersections)} tile intersections, more than its "
                "max_intersections: its outputs are NaN; render again with a larger "
                "max_intersections, or None"
            )
        stages.raise_for_input_status(status)


def rasterize(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
    features: torch.Tensor | None = None,
    background: torch.Tensor | None = None,
    near: float = 0.01,
    far: float = 1e10,
    max_intersections: int | None = None,
) -> RasterOutput:
    """Render 3D Gaussians into colour, features, depth and alpha in one pass.

    One projection, one depth sort and one blend produce every output; the backward
    pass returns gradients for every Gaussian parameter and for the camera pose.

    Args:
        means: [N, 3] float32 centres in world coordinates (any length unit; depth comes
            out in the same unit).
        quats: [N, 4] float32 rotations as quaternions (w, x, y, z), scalar first. Need
            not be unit length: they are normalised inside, with the gradient flowing
            through the normalisation. Ignored (zero gradient) for isotropic scales.
        scales: [N, 3] float32 standard deviations along the Gaussian's rotated axes, or
            [N, 1] for isotropic Gaussians (spheres). Already activated: positive, in
            world units (pass ``exp(log_scales)``, not log-scales).
        opacities: [N] or [N, 1] float32 in (0, 1), already activated (pass
            ``sigmoid(logits)``, not logits).
        colors: [N, 3] float32 colours, usually in [0, 1] (not clamped).
        viewmat: [4, 4] float32 world-to-camera transform (the inverse of the camera
            pose), OpenCV camera axes: x right, y down, z forward; last row [0, 0, 0, 1].
            Must be finite. Differentiable: this is the camera-pose gradient.
        K: [3, 3] float32 pinhole intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in
            pixels, OpenCV pixel-centre convention: the centre of pixel (u, v) is at image
            coordinates (u, v), so cx = (width - 1) / 2 is the middle of the image (599.5
            for 1200 pixels). No skew, no distortion.
        width: image width in pixels (1 to 32768).
        height: image height in pixels (1 to 32768).
        features: optional [N, C] float32 per-Gaussian features (semantics, embeddings),
            blended exactly like colours; C is chosen at run time and may be 0. None
            means C = 0.
        background: optional [3] float32 colour composited behind the Gaussians, into
            ``color`` only (not features, depth or alpha). None means black.
        near: Gaussians whose centre has camera-space depth z < near are culled (> 0).
        far: Gaussians whose centre has z > far are culled (> near).
        max_intersections: None, or the most (tile, Gaussian) pairs the call may have
            (an int >= 0), for loops that render the same scene again and again (SLAM).
            None: a CUDA call waits once for the GPU, to size its buffers exactly. An
            int: its buffers are sized for that many and it does not wait, so the host
            can queue the next work while the GPU renders; a call that turns out to have
            more renders NaN and says so in ``status`` (so do CUDA input errors, instead
            of a ValueError). ``intersections`` then tells the count to size the next
            call with. The CPU, which counts on the host anyway, keeps the same capacity
            semantics (and raises input errors), at no gain.

    All tensors must be on the same device (CPU or one CUDA device), float32, and are
    made contiguous if they are not.

    Returns:
        A :class:`RasterOutput` with ``color`` [H, W, 3], ``features`` [H, W, C],
        ``depth`` [H, W, 1], ``alpha`` [H, W, 1] and ``radii`` [N].

    Gradients:
        Every float output is differentiable with respect to means, quats, scales,
        opacities, colors, features, background and viewmat. K, width, height, near and
        far are not differentiated, nor are ``radii``. The viewmat gradient is the full
        [4, 4] derivative of the loss (its last row is zero); to optimise a pose, make
        viewmat a differentiable function of your pose parameters (e.g. a quaternion and
        a translation) and let autograd chain through it. The pose gradient is computed
        and reduced inside the kernels, not by transforming the Gaussians in torch.
        When none of opacities, colors, features and background requires a gradient
        (camera tracking), the backward skips the per-Gaussian appearance gradients.

    Numerics:
        The same in every backend and in the pure-PyTorch reference
        (:func:`gs3lam.rasterizer.reference.rasterize_reference`):

        - EWA splatting: the 2D covariance J W Sigma W^T J^T is dilated by 0.3 px^2 on
          its diagonal; the Jacobian uses x/z and y/z clamped to the image extent plus
          15 % per side.
        - Each Gaussian is cut at 3 sigma (Mahalanobis distance); tiles of 16 x 16 pixels.
        - alpha_i = min(0.99, o_i * exp(-0.5 d^T Sigma'^-1 d)); contributions with
          alpha_i < 1/255 are skipped.
        - Front-to-back order by camera-space depth, ties by index; a pixel stops before
          its transmittance would fall below 1e-4.
        - Forward and backward agree exactly on which Gaussians contributed to each pixel.

    Backends:
        The backend is chosen by the tensors' device: CPU tensors use the C++/OpenMP
        code, CUDA tensors the CUDA kernels (when the build has them:
        ``gs3lam._C.backends()``). No difference in results is intended: both run the
        same per-Gaussian and per-pixel arithmetic (csrc/core) and are tested against the
        reference. The CPU backward is deterministic; the CUDA backward sums per-Gaussian
        and pose gradients with atomics, so its last bits vary from run to run.

    Performance:
        - Keep tensors float32, contiguous and on the device you render on; anything else
          is converted or rejected before the native code runs.
        - Isotropic scales ([N, 1]) skip the rotation and are cheaper to project.
        - Cost grows with the number of (tile, Gaussian) overlaps: large screen-space
          Gaussians, i.e. large scales close to the camera, are the expensive ones.
        - The CPU backend uses ``torch.get_num_threads()`` OpenMP threads; set it with
          ``torch.set_num_threads`` (or OMP_NUM_THREADS) to the cores you have.
        - For pose-only optimisation, leave requires_grad off on the Gaussian
          parameters (see Gradients).
        - On CUDA the call does not synchronise the host except to size the
          intersection buffer (not even that with ``max_intersections``); it runs on
          torch's current stream.

    Bad values (see ``gs3lam/rasterizer/validation.py``; fuzzed by tests/rasterizer/fuzz.py):
        - NaN or infinite means, quats or scales, a zero quaternion, a centre at or
          behind the camera (depth < near) or beyond ``far``: that Gaussian is culled
          (radius 0, no contribution, zero gradients); the rest renders normally.
        - Negative scales are used squared (their sign is ignored); opacities above
          1 saturate at alpha 0.99, those whose alpha falls below 1/255 (including
          negative ones) are skipped.
        - NaN or infinite opacities, colors, features or background: ValueError,
          checked by the native stages on the way rather than in a pass of their own
          (on the CPU while binning packs the blend's records, the background in the
          blend; for CUDA tensors on the device, reported with the intersection count,
          so that validation adds no host sync to a call).
        - viewmat's rotation block is not checked for orthonormality: a scaled one
          renders the correspondingly scaled scene (gs3lam's SLAM only passes rigid ones).

    Raises:
        ValueError: naming the argument, for a wrong shape, dtype, device, a
            non-finite camera or appearance input, an invalid size or clip plane,
            or (CPU) a call whose buffers exceed the memory available. On CUDA an
            oversized call raises torch.OutOfMemoryError from torch's allocator.
        RuntimeError: for CUDA tensors when the build has no CUDA backend or was not
            compiled for the GPU's architecture, saying how to rebuild.

    Example:
        >>> import torch, gs3lam
        >>> n = 100
        >>> means = torch.randn(n, 3) * 0.3 + torch.tensor([0.0, 0.0, 2.0])
        >>> quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1)
        >>> scales = torch.full((n, 1), 0.05)
        >>> opacities, colors = torch.full((n,), 0.9), torch.rand(n, 3)
        >>> viewmat = torch.eye(4)  # camera at the origin, looking along +z
        >>> K = torch.tensor([[80.0, 0, 31.5], [0, 80.0, 23.5], [0, 0, 1]])
        >>> out = gs3lam.rasterize(means, quats, scales, opacities, colors, viewmat, K, 64, 48)
        >>> out.color.shape, out.depth.shape, out.radii.shape
        (torch.Size([48, 64, 3]), torch.Size([48, 64, 1]), torch.Size([100]))
    """
    # Opacities, colours, features and background are checked for non-finite values on
    # the way by the native stages (stages.bin_gaussians and stages.blend on the CPU, the
    # projection on CUDA).
    x = check_inputs(means, quats, scales, opacities, colors, viewmat, K, width, height,
                     features, background, near, far, check_values=False)  # fmt: skip
    capacity = check_capacity(max_intersections)
    if x.viewmat.is_cuda:
        # Checked on the device and reported with the intersection count, so
        # validation costs no extra host sync (stages.bin_gaussians).
        check_cuda_device(x.viewmat.device.index)
    else:
        check_camera(x.viewmat, x.K)

    cam = stages.Camera(x.viewmat.detach().contiguous(), x.K.detach().contiguous(), x.width,
                        x.height, x.near, x.far)  # fmt: skip
    color, feats, depth, alpha, radii, intersections, status = RasterizeGaussians.apply(
        x.means.contiguous(),
        x.quats.contiguous(),
        x.scales.contiguous(),
        x.opacities.contiguous(),
        x.colors.contiguous(),
        x.features.contiguous(),
        x.background.contiguous(),
        x.viewmat,
        cam,
        capacity,
    )
    return RasterOutput(color=color, features=feats, depth=depth, alpha=alpha, radii=radii,
                        intersections=intersections, status=status)  # fmt: skip

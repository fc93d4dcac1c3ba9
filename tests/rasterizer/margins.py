"""Distance of a scene to every discontinuity of the renderer, computed in float64.

The rasterizer is piecewise smooth. A float32 renderer and a float64 oracle can
disagree by O(1) where a (pixel, Gaussian) pair sits on one of its edges:

  * the 3-sigma cut: power = -4.5 (a jump of o * exp(-4.5) when that is >= 1/255);
  * the alpha floor: o * G = 1/255 (a jump of 1/255);
  * the alpha clamp: o * G = 0.99 (a kink: the gradient jumps);
  * the transmittance stop: T after a Gaussian = 1e-4 (a jump);
  * the depth order: two Gaussians covering a pixel at (nearly) the same depth;
  * the x/z, y/z clamp of the EWA Jacobian (a kink, per Gaussian);
  * the near / far cut (a jump, per Gaussian);
  * and, for the integer radii only, ceil(3 sqrt(lambda_max)) and the on-image test.

``analyse`` measures, for every pair, the margin to each of these in units where
float32 rounding is ~1e-6 or less, and marks a pixel *risky* when any pair at it
is within ``eps`` of an edge (``eps`` is ~100x the float32 error).
Tests compare native and reference only on pixels that are not risky (forward),
or with upstream gradients zeroed on risky pixels (backward), which removes the
edges from the comparison exactly. They also assert that few pixels are risky and
that the edges are actually exercised nearby (cut pairs, clamped pairs, stopped
pixels, clamped Jacobians), so the comparison is neither vacuous nor blind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from gs3lam.rasterizer.reference import (
    ALPHA_MAX,
    ALPHA_MIN,
    FRUSTUM_MARGIN,
    SIGMA_EXTENT,
    TRANSMITTANCE_MIN,
    project_reference,
)

from .scenes import Scene

POWER_CUT = -0.5 * SIGMA_EXTENT**2


@dataclass(frozen=True)
class Margins:
    eps: float
    risky: torch.Tensor  # [H, W] bool: some pair at the pixel is within eps of an edge
    radius_safe: torch.Tensor  # [N] bool: the integer radius cannot differ in float32
    visible: torch.Tensor  # [N] bool: radius > 0 in float64
    contributing: torch.Tensor  # [N] bool: weight > 0 at some non-risky pixel (float64)
    last_rank: torch.Tensor  # [H, W] int64: front-to-back rank among visible Gaussians of
    #                          the last one with weight > 0 (-1 if none)
    jacobian_clamped: torch.Tensor  # [N] bool: visible, x/z or y/z beyond the clamp
    clip_margin: float  # min |z - near|, |z - far| over all Gaussians
    z_max: float  # largest camera depth of a visible Gaussian (1.0 if none): the depth scale
    jacobian_margin: float  # min distance (px) of fx x/z, fy y/z to a clamp bound (visible ones)
    # How much each edge is exercised (pairs with the behaviour, float64):
    n_cut_pairs: int  # o * G >= 1/255 but power < -4.5: removed by the 3-sigma cut only
    n_clamped_pairs: int  # contributing with o * G > 0.99
    n_stopped_pixels: int  # pixels where the transmittance stop dropped a Gaussian
    # Smallest margins seen over all pairs (for messages):
    min_margin: dict[str, float]

    @property
    def risky_fraction(self) -> float:
        return float(self.risky.double().mean())

    def summary(self) -> str:
        m = ", ".join(f"{k}={v:.2e}" for k, v in self.min_margin.items())
        return (
            f"risky={int(self.risky.sum())}/{self.risky.numel()} px, "
            f"visible={int(self.visible.sum())}, contributing={int(self.contributing.sum())}, "
            f"cut pairs={self.n_cut_pairs}, clamped pairs={self.n_clamped_pairs}, "
            f"stopped px={self.n_stopped_pixels}, "
            f"jacobian-clamped={int(self.jacobian_clamped.sum())}, "
            f"clip margin={self.clip_margin:.2e}, jacobian margin={self.jacobian_margin:.2e}; "
            f"min pair margins: {m}"
        )


def analyse(
    scene: Scene,
    eps: float = 1e-3,
    eps_depth: float = 1e-5,
    eps_jacobian: float = 1e-3,
    chunk: int = 1024,
) -> Margins:
    """Margins of ``scene`` (its float32 values, evaluated in float64) to every edge.

    eps: margin in power units (= log alpha units) for the cut, floor and clamp,
        in log T for the transmittance stop, and in pixels for the radius. The
        float32 renderer's power differs from float64 by up to ~2e-5 on the test
        scenes, so 1e-3 is a 50x safety factor.
    eps_depth: absolute depth gap below which two Gaussians at a pixel may swap
        (float32 depths differ from float64 by < 5e-7 at depths <= 5).
    eps_jacobian: margin of x/z, y/z to the Jacobian clamp bounds, in pixels
        (fx * |x/z - bound|; float32 puts x/z within ~1e-7 relative).
    """
    s = scene.to(torch.float64)
    H, W, N = s.height, s.width, s.n
    means2d, conics, z, radii = project_reference(
        s.means, s.quats, s.scales, s.viewmat, s.K, W, H, s.near, s.far
    )
    visible = radii > 0
    valid_z = (z >= s.near) & (z <= s.far)
    clip_margin = (
        float(torch.minimum((z - s.near).abs(), (z - s.far).abs()).min()) if N else math.inf
    )

    # Jacobian clamp (per Gaussian).
    R, t = s.viewmat[:3, :3], s.viewmat[:3, 3]
    p = s.means @ R.T + t
    fx, fy, cx, cy = s.K[0, 0], s.K[1, 1], s.K[0, 2], s.K[1, 2]
    zs_safe = torch.where(valid_z, z, torch.ones_like(z))
    rx, ry = p[:, 0] / zs_safe, p[:, 1] / zs_safe
    bx = (-(cx + FRUSTUM_MARGIN * W) / fx, (W - 1 - cx + FRUSTUM_MARGIN * W) / fx)
    by = (-(cy + FRUSTUM_MARGIN * H) / fy, (H - 1 - cy + FRUSTUM_MARGIN * H) / fy)
    # In pixels: (x/z - bound) * fx.
    jac_dist = torch.stack(
        [
            (rx - bx[0]).abs() * fx,
            (rx - bx[1]).abs() * fx,
            (ry - by[0]).abs() * fy,
            (ry - by[1]).abs() * fy,
        ]
    ).amin(0)
    jac_risky = valid_z & (jac_dist < eps_jacobian)
    jac_clamped = visible & ((rx < bx[0]) | (rx > bx[1]) | (ry < by[0]) | (ry > by[1]))
    jacobian_margin = float(jac_dist[visible].min()) if visible.any() else math.inf

    # Integer radius: ceil(3 sqrt(lambda_max)) and the on-image test.
    a, b, c = conics.unbind(-1)
    det_conic = a * c - b * b
    ca, cb, cc = c / det_conic, -b / det_conic, a / det_conic  # the dilated 2D covariance
    mid = 0.5 * (ca + cc)
    lam = mid + torch.sqrt(torch.clamp(mid * mid - (ca * cc - cb * cb), min=0.0))
    ext = SIGMA_EXTENT * torch.sqrt(lam)
    frac = torch.minimum(ext - torch.floor(ext), torch.ceil(ext) - ext)
    r = torch.ceil(ext)
    u, v = means2d.unbind(-1)
    on_img = torch.stack(
        [(u + r).abs(), (u - r - (W - 1)).abs(), (v + r).abs(), (v - r - (H - 1)).abs()]
    ).amin(0)
    radius_safe = ~valid_z | ((frac > eps) & (on_img > eps))
    radius_safe = radius_safe & ((z - s.near).abs() > eps_depth) & ((z - s.far).abs() > eps_depth)

    # Pairs: every Gaussian with a valid depth, front to back (ties by index).
    ids = torch.nonzero(valid_z).squeeze(1)
    ids = ids[torch.sort(z[ids], stable=True).indices]
    op = s.opacities[ids]
    log_op = torch.log(op)
    cut_active = (log_op + POWER_CUT) > math.log(ALPHA_MIN)  # the cut removes alpha >= 1/255
    zg, vis_g, jac_g = z[ids], visible[ids], jac_risky[ids]
    ga, gb, gc = conics[ids].unbind(-1)

    ys, xs = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    xs, ys = xs.reshape(-1), ys.reshape(-1)
    risky = torch.zeros(H * W, dtype=torch.bool)
    contributing = torch.zeros(N, dtype=torch.bool)
    last_rank = torch.full((H * W,), -1, dtype=torch.int64)
    rank = torch.cumsum(vis_g.long(), 0) - 1  # rank of each sorted entry among visible ones
    n_cut = n_clamp = n_stop = 0
    inf = torch.tensor(math.inf, dtype=torch.float64)
    mins = {k: math.inf for k in ("cut", "floor", "clamp", "stop", "depth")}
    for start in range(0, H * W if ids.numel() else 0, chunk):
        sl = slice(start, start + chunk)
        dx = xs[sl, None] - means2d[ids, 0]
        dy = ys[sl, None] - means2d[ids, 1]
        power = -0.5 * (ga * dx * dx + gc * dy * dy) - gb * dx * dy
        log_og = log_op + power
        near_cut = (power - POWER_CUT).abs()
        near_floor = (log_og - math.log(ALPHA_MIN)).abs()
        near_clamp = (log_og - math.log(ALPHA_MAX)).abs()
        inside = power > POWER_CUT - eps
        r_cut = cut_active & (near_cut < eps)
        r_floor = inside & (near_floor < eps)
        r_clamp = inside & (near_clamp < eps)
        possible = inside & (log_og > math.log(ALPHA_MIN) - eps)  # may contribute in float32

        og = torch.exp(log_og)
        kept = vis_g & (power >= POWER_CUT) & (og >= ALPHA_MIN)
        alpha = torch.where(kept, torch.clamp(og, max=ALPHA_MAX), torch.zeros_like(og))
        T_after = torch.cumprod(1.0 - alpha, dim=1)
        stopped = (T_after < TRANSMITTANCE_MIN) & (alpha > 0)
        near_stop = torch.where(
            alpha > 0, (torch.log(T_after) - math.log(TRANSMITTANCE_MIN)).abs(), inf
        )
        r_stop = near_stop < eps
        # Depth gap to the previous possibly contributing Gaussian at the same pixel.
        zc = torch.where(possible, zg, -inf)
        prev = torch.cummax(zc, dim=1).values
        prev = torch.cat([torch.full_like(prev[:, :1], -math.inf), prev[:, :-1]], dim=1)
        gap = torch.where(possible, zg - prev, inf)
        r_depth = gap < eps_depth
        r_jac = possible & jac_g
        risky[sl] = (r_cut | r_floor | r_clamp | r_stop | r_depth | r_jac).any(1)

        weight = alpha > 0
        weight &= ~stopped
        n_cut += int((vis_g & (power < POWER_CUT) & (og >= ALPHA_MIN)).sum())
        n_clamp += int((weight & (og > ALPHA_MAX)).sum())
        n_stop += int(stopped.any(1).sum())
        contributing[ids] |= (weight & ~risky[sl, None]).any(0)
        last_rank[sl] = torch.where(weight, rank, torch.full_like(rank, -1)).amax(1)
        for key, dist, where in (
            ("cut", near_cut, cut_active.expand_as(near_cut)),
            ("floor", near_floor, inside),
            ("clamp", near_clamp, inside),
            ("stop", near_stop, alpha > 0),
            ("depth", gap, possible),
        ):
            d = dist[where]
            if d.numel():
                mins[key] = min(mins[key], float(d.min()))

    return Margins(
        eps=eps,
        risky=risky.reshape(H, W),
        radius_safe=radius_safe,
        visible=visible,
        contributing=contributing,
        last_rank=last_rank.reshape(H, W),
        jacobian_clamped=jac_clamped,
        clip_margin=clip_margin,
        z_max=float(z[visible].max()) if visible.any() else 1.0,
        jacobian_margin=jacobian_margin,
        n_cut_pairs=n_cut,
        n_clamped_pairs=n_clamp,
        n_stopped_pixels=n_stop,
        min_margin=mins,
    )

"""The CUDA forward of rasterize(): the stages of ``stages.py`` in one pass over the host.

With the GPU this fast, a forward call at a few hundred thousand Gaussians is paced by the
host: every allocation, view and launch before the blend is queued delays it. So this pass
makes two allocations before the first kernel, the blend's four outputs while the GPU
projects and sorts, and one after the count (two when the tile sort needs more storage
than the depth sort's); it makes no view until the blend is queued, and builds the
dataclasses the backward keeps while the GPU blends. The results are those of
``stages.project``, ``stages.bin_gaussians`` and ``stages.blend`` called in turn.
"""

from __future__ import annotations

import torch

from gs3lam.rasterizer import stages


def forward(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    features: torch.Tensor,
    background: torch.Tensor,
    cam: stages.Camera,
    capacity: int | None,
) -> tuple[stages.Projection, stages.TileBins, stages.Blended]:
    """Inputs as RasterizeGaussians.forward takes them (validated, contiguous, on one
    CUDA device). The Projection comes without the depth sort's scratch."""
    dev, n, c = means.device, means.shape[0], features.shape[1]
    h, w = cam.height, cam.width
    scratch_layout = stages.presort_layout(n, stages.blend_scratch_floats(c), projected=False)
    outputs = stages.allocate(stages.projection_layout(n), dev)
    presort = stages.allocate(scratch_layout, dev)
    appearance = (colors, features, background)
    stages.launch_projection(means, quats, scales, opacities, cam, appearance, outputs, presort,
                             projected=False)  # fmt: skip
    o = stages.part_pointers(outputs, stages.projection_layout(n))
    stages.launch_presort(dev, n, presort, o["report"], capacity)

    # While the GPU projects and sorts.
    kw = {"device": dev, "dtype": torch.float32}
    color, feats = torch.empty(h, w, 3, **kw), torch.empty(h, w, c, **kw)
    depth, alpha = torch.empty(h, w, **kw), torch.empty(h, w, 1, **kw)
    # The call's one host sync (none with a capacity).
    n_isect, ranks = stages.read_count(dev, n, capacity)
    layout = stages.bins_layout(n_isect, w, h, w * h)
    entries = stages.allocate(layout, dev)
    pair = stages.launch_binning(dev, n, ranks, presort, o["records"], o["report"], n_isect,
                                 capacity, cam, entries, layout)  # fmt: skip
    e = stages.part_pointers(entries, layout)
    stages.launch_blend(
        cam, (o["records"],), colors, features, background,
        (e[f"ids{pair}"], e["starts"], e[f"keys{pair}"], e["plan"]),
        presort.data_ptr() + scratch_layout["blend"], 0 if capacity is None else o["report"],
        (color.data_ptr(), feats.data_ptr() if c else 0, depth.data_ptr(), e["transmittance"],
         e["n_contrib"], alpha.data_ptr()),
    )  # fmt: skip

    # While the GPU blends: the views the backward and the caller need.
    proj = stages.cuda_projection(outputs, opacities, None)
    report = None if capacity is None else proj.report
    bins = stages.cuda_bins(entries, layout, pair, n_isect, cam, report)
    blended = stages.Blended(
        color=color, features=feats, depth=depth, alpha=alpha,
        transmittance=stages.part(entries, layout, "transmittance", torch.float32, h, w),
        n_contrib=stages.part(entries, layout, "n_contrib", torch.int32, h, w),
    )  # fmt: skip
    return proj, bins, blended

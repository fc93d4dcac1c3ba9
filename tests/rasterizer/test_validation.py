"""Bad input to gs3lam.rasterize raises ValueError naming the argument: before native code
runs, except for non-finite appearance values, which the native stages find on the way."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

import gs3lam
from gs3lam.rasterizer.reference import rasterize_reference

N, C, W, H = 7, 3, 24, 16
TENSORS = (
    "means",
    "quats",
    "scales",
    "opacities",
    "colors",
    "features",
    "background",
    "viewmat",
    "K",
)


def good_args() -> dict:
    g = torch.Generator().manual_seed(0)
    means = torch.rand(N, 3, generator=g) - 0.5
    means[:, 2] += 3.0
    return {
        "means": means,
        "quats": torch.randn(N, 4, generator=g),
        "scales": 0.05 + 0.1 * torch.rand(N, 3, generator=g),
        "opacities": 0.2 + 0.6 * torch.rand(N, generator=g),
        "colors": torch.rand(N, 3, generator=g),
        "viewmat": torch.eye(4),
        "K": torch.tensor([[20.0, 0.0, (W - 1) / 2], [0.0, 20.0, (H - 1) / 2], [0.0, 0.0, 1.0]]),
        "width": W,
        "height": H,
        "features": torch.rand(N, C, generator=g),
        "background": torch.tensor([0.1, 0.2, 0.3]),
    }


@pytest.mark.parametrize("renderer", [gs3lam.rasterize, rasterize_reference])
def test_no_background_is_black(renderer):
    args = good_args()
    black = renderer(**{**args, "background": torch.zeros(3)}).color
    args.pop("background")
    for _ in range(2):  # the second call takes the kept black tensor
        assert torch.equal(renderer(**args).color, black)


def expect_error(argname: str, fn=gs3lam.rasterize, exc=ValueError, **changes):
    args = good_args()
    args.update(changes)
    with pytest.raises(exc, match=rf"\b{re.escape(argname)}\b"):
        fn(**args)


def test_good_arguments_render():
    out = gs3lam.rasterize(**good_args())
    assert float(out.alpha.max()) > 0.1  # so the failures below are due to the change


BAD_SHAPES = [
    ("means", (N, 2)), ("means", (N,)), ("means", (N, 3, 1)), ("means", (1, N, 3)),
    ("quats", (N, 3)), ("quats", (N + 1, 4)), ("quats", (N * 4,)),
    ("scales", (N, 2)), ("scales", (N + 1, 3)), ("scales", (N,)), ("scales", (N, 4)),
    ("opacities", (N + 1,)), ("opacities", (N, 2)), ("opacities", (1, N)), ("opacities", ()),
    ("colors", (N, 4)), ("colors", (N - 1, 3)), ("colors", (N,)),
    ("features", (N,)), ("features", (N + 1, C)), ("features", (N, C, 1)),
    ("background", (4,)), ("background", (1, 3)), ("background", ()),
    ("viewmat", (3, 4)), ("viewmat", (4, 4, 1)), ("viewmat", (16,)),
    ("K", (4, 4)), ("K", (3, 4)), ("K", (9,)), ("K", (2, 2)),
]  # fmt: skip


@pytest.mark.parametrize("name, shape", BAD_SHAPES, ids=[f"{n}{list(s)}" for n, s in BAD_SHAPES])
def test_wrong_shape(name, shape):
    expect_error(name, **{name: torch.rand(shape)})


# The reference flattens opacities of any shape with N elements ([1, N] is fine there).
REF_BAD_SHAPES = [b for b in BAD_SHAPES if not (b[0] == "opacities" and math.prod(b[1]) == N)]


@pytest.mark.parametrize(
    "name, shape", REF_BAD_SHAPES, ids=[f"{n}{list(s)}" for n, s in REF_BAD_SHAPES]
)
def test_reference_wrong_shape(name, shape):
    expect_error(name, fn=rasterize_reference, **{name: torch.rand(shape)})


@pytest.mark.parametrize(
    "dtype", [torch.float64, torch.float16, torch.int32, torch.int64, torch.bool]
)
@pytest.mark.parametrize("name", TENSORS)
def test_wrong_dtype(name, dtype):
    value = good_args()[name]
    expect_error(name, **{name: value.to(dtype)})


@pytest.mark.parametrize("name", TENSORS[1:])
def test_device_mix(name):
    """One tensor on another device ('meta': no data, no CUDA needed) is a ValueError."""
    expect_error(name, **{name: good_args()[name].to("meta")})


def test_means_on_a_device_without_backend():
    expect_error("means", means=good_args()["means"].to("meta"))


def test_all_on_a_device_without_backend_fails_cleanly():
    """Every tensor on 'meta' (a device without a backend): a ValueError naming means."""
    args = {k: (v.to("meta") if isinstance(v, torch.Tensor) else v) for k, v in good_args().items()}
    with pytest.raises(ValueError, match="means"):
        gs3lam.rasterize(**args)


def test_numpy_integer_sizes_are_accepted():
    import numpy as np

    args = good_args()
    out = gs3lam.rasterize(**{**args, "width": np.int64(args["width"]), "height": np.int32(8)})
    assert out.color.shape[:2] == (8, args["width"])


def _viewmat_with(i: int, j: int, value: float) -> torch.Tensor:
    vm = torch.eye(4)
    vm[i, j] = value
    return vm


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("pos", [(0, 0), (1, 2), (2, 3), (3, 3)])
def test_non_finite_viewmat(pos, value):
    expect_error("viewmat", viewmat=_viewmat_with(*pos, value))


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("name", ["opacities", "colors", "features", "background"])
@pytest.mark.parametrize("fn", [gs3lam.rasterize, rasterize_reference], ids=["native", "reference"])
def test_non_finite_appearance(fn, name, value):
    """Checked for every Gaussian, also one behind the camera that no pixel sees (the
    native CPU path checks while packing the visible ones' records)."""
    args = good_args()
    args["means"][0, 2] = -3.0
    bad = args[name].clone()
    bad.view(-1)[0] = value
    expect_error(name, fn=fn, **{name: bad, "means": args["means"]})


@pytest.mark.parametrize(
    "row", [[0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 2.0], [0.0, 0.0, 0.0, 0.0], [1e-3, 0.0, 0.0, 1.0]]
)
def test_viewmat_last_row(row):
    vm = torch.eye(4)
    vm[3] = torch.tensor(row)
    expect_error("viewmat", viewmat=vm)


@pytest.mark.parametrize(
    "pos, value",
    [
        ((0, 0), 0.0),
        ((0, 0), -20.0),
        ((1, 1), 0.0),
        ((1, 1), -1.0),
        ((0, 0), math.nan),
        ((1, 2), math.inf),
        ((0, 1), 0.5),
        ((2, 0), 1.0),
        ((2, 2), 2.0),
    ],
)
def test_bad_intrinsics(pos, value):
    K = good_args()["K"].clone()
    K[pos] = value
    expect_error("K", K=K)


@pytest.mark.parametrize("name", ["width", "height"])
@pytest.mark.parametrize(
    "value", [0, -1, -64, 16.0, 16.5, "16", None, True, np.float32(16), 1 << 20]
)
def test_bad_image_size(name, value):
    expect_error(name, **{name: value})


@pytest.mark.parametrize("near, far, argname", [
    (0.0, 10.0, "near"), (-1.0, 10.0, "near"), (math.nan, 10.0, "near"), (math.inf, 1e12, "near"),
    (1.0, 1.0, "far"), (1.0, 0.5, "far"), (1.0, math.nan, "far"), (0.01, -5.0, "far"),
    ("a", 10.0, "near"), (None, 10.0, "near"), (0.01, None, "far"),
])  # fmt: skip
def test_bad_clip_planes(near, far, argname):
    expect_error(argname, near=near, far=far)


NON_TENSORS = [
    (name, kind)
    for name in TENSORS
    for kind in ("list", "numpy", "none", "float")
    if not (kind == "none" and name in ("features", "background"))  # None: the default
]


@pytest.mark.parametrize("name, kind", NON_TENSORS)
def test_non_tensor_inputs(name, kind):
    value = good_args()[name]
    bad = {"list": value.tolist(), "numpy": value.numpy(), "none": None, "float": 1.0}[kind]
    expect_error(name, **{name: bad})


def test_optional_arguments_and_shapes_that_are_accepted():
    args = good_args()
    base = gs3lam.rasterize(**args)
    # opacities [N, 1] is the same as [N].
    alt = gs3lam.rasterize(**dict(args, opacities=args["opacities"][:, None]))
    assert torch.equal(alt.color, base.color)
    # No background is black; no features gives an [H, W, 0] output.
    plain = gs3lam.rasterize(**dict(args, background=None, features=None))
    assert torch.equal(plain.alpha, base.alpha) and plain.features.shape == (H, W, 0)
    bg = args["background"] * (1 - base.alpha)
    assert torch.allclose(plain.color + bg, base.color, atol=1e-6)
    # Isotropic scales [N, 1].
    iso = gs3lam.rasterize(**dict(args, scales=args["scales"][:, :1]))
    assert iso.color.shape == (H, W, 3)
    # near and far as ints are numbers too.
    assert torch.equal(gs3lam.rasterize(**dict(args, near=1, far=100)).radii, base.radii)


@pytest.mark.parametrize("name", TENSORS)
def test_reference_non_tensor_inputs(name):
    expect_error(name, fn=rasterize_reference, **{name: good_args()[name].tolist()})


@pytest.mark.parametrize("channels", [0, 4, 16, 20, 21, 200])
def test_memory_estimate_counts_the_native_blend_records(channels):
    from gs3lam.rasterizer import validation
    from gs3lam.rasterizer._native import native

    c = native()
    stride_floats = c.blend_record_floats_cpu(2, channels) - c.blend_record_floats_cpu(1, channels)
    assert validation.packed_record_bytes(channels) == 4 * stride_floats

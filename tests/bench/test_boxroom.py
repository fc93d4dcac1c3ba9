import math

import pytest
import torch

from gs3lam.bench.boxroom import ROOM_MAX, ROOM_MIN, BoxRoomScene, make_boxroom

TENSOR_FIELDS = ("means", "quats", "scales", "opacities", "colors", "features", "viewmat", "K")


def camera_centre(scene: BoxRoomScene) -> torch.Tensor:
    rotation, translation = scene.viewmat[:3, :3].double(), scene.viewmat[:3, 3].double()
    return -rotation.T @ translation


def project(scene: BoxRoomScene):
    """Camera-frame depth z and pixel coordinates (u, v) of every mean."""
    points = scene.means.double() @ scene.viewmat[:3, :3].double().T + scene.viewmat[:3, 3].double()
    z = points[:, 2]
    K = scene.K.double()
    u = K[0, 0] * points[:, 0] / z + K[0, 2]
    v = K[1, 1] * points[:, 1] / z + K[1, 2]
    return z, u, v


def on_room_surface(means: torch.Tensor, tol: float = 1e-5) -> torch.Tensor:
    lo = torch.tensor(ROOM_MIN, dtype=means.dtype)
    hi = torch.tensor(ROOM_MAX, dtype=means.dtype)
    return ((means - lo).abs() < tol).any(dim=1) | ((means - hi).abs() < tol).any(dim=1)


def test_same_seed_gives_identical_scene_and_other_seed_differs():
    first = make_boxroom(20_000, 64, 48, 4, seed=3)
    second = make_boxroom(20_000, 64, 48, 4, seed=3)
    for name in TENSOR_FIELDS:
        assert torch.equal(getattr(first, name), getattr(second, name)), name
    other = make_boxroom(20_000, 64, 48, 4, seed=4)
    assert not torch.equal(first.means, other.means)


def test_isotropic_flag_changes_only_the_scales():
    anisotropic = make_boxroom(5_000, 64, 48, 4, seed=1)
    isotropic = make_boxroom(5_000, 64, 48, 4, seed=1, isotropic=True)
    for name in ("means", "quats", "opacities", "colors", "features"):
        assert torch.equal(getattr(anisotropic, name), getattr(isotropic, name)), name


@pytest.mark.parametrize("isotropic", [False, True])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_shapes_dtypes_and_value_ranges(isotropic, dtype):
    n, n_features = 10_000, 7
    scene = make_boxroom(n, 80, 60, n_features, dtype=dtype, isotropic=isotropic)
    assert scene.means.shape == (n, 3)
    assert scene.quats.shape == (n, 4)
    assert scene.scales.shape == (n, 1 if isotropic else 3)
    assert scene.opacities.shape == (n,)
    assert scene.colors.shape == (n, 3)
    assert scene.features.shape == (n, n_features)
    assert scene.viewmat.shape == (4, 4)
    assert scene.K.shape == (3, 3)
    assert (scene.width, scene.height) == (80, 60)
    assert scene.num_gaussians == n
    for name in TENSOR_FIELDS:
        tensor = getattr(scene, name)
        assert tensor.dtype == dtype, name
        assert tensor.device.type == "cpu", name
        assert tensor.is_contiguous(), name
        assert torch.isfinite(tensor).all(), name

    assert torch.allclose(scene.quats.norm(dim=1), torch.ones(n, dtype=dtype), atol=1e-6)
    assert (scene.scales > 0).all()
    assert ((scene.opacities > 0) & (scene.opacities < 1)).all()
    assert ((scene.colors >= 0) & (scene.colors <= 1)).all()
    # N(0, 1) features and sigmoid(N(1, 1)) opacities, roughly
    assert abs(scene.features.mean().item()) < 0.05
    assert abs(scene.features.std().item() - 1.0) < 0.05
    assert abs(scene.opacities.median().item() - 1 / (1 + math.exp(-1))) < 0.02


def test_as_kwargs_matches_rasterize_signature():
    scene = make_boxroom(10, 32, 24, 2)
    kwargs = scene.as_kwargs()
    assert set(kwargs) == {
        "means",
        "quats",
        "scales",
        "opacities",
        "colors",
        "viewmat",
        "K",
        "width",
        "height",
        "features",
    }
    assert kwargs["means"] is scene.means and kwargs["width"] == 32 and kwargs["height"] == 24


def test_means_lie_inside_the_room():
    scene = make_boxroom(50_000, 64, 48)
    assert (ROOM_MIN, ROOM_MAX) == ((-3.0, -2.0, 0.0), (3.0, 2.0, 3.0))  # 6 x 4 x 3 m
    lo = torch.tensor(ROOM_MIN) - 1e-5
    hi = torch.tensor(ROOM_MAX) + 1e-5
    assert ((scene.means >= lo) & (scene.means <= hi)).all()


def test_gaussians_are_uniform_by_area_over_room_faces():
    scene = make_boxroom(200_000, 64, 48, 0)
    ceiling = (scene.means[:, 2] - ROOM_MAX[2]).abs() < 1e-5  # 6 x 4 m, no box reaches it
    back_wall = (scene.means[:, 0] - ROOM_MIN[0]).abs() < 1e-5  # 4 x 3 m, boxes keep off walls
    ratio = ceiling.sum().item() / back_wall.sum().item()
    assert ratio == pytest.approx(24.0 / 12.0, rel=0.05)


@pytest.mark.parametrize("seed", range(12))
def test_boxes_stand_on_the_floor_away_from_the_camera(seed):
    scene = make_boxroom(5_000, 64, 48, 0, seed=seed)
    box_points = scene.means[~on_room_surface(scene.means)]
    assert box_points.shape[0] > 0.05 * scene.num_gaussians  # the boxes are there
    assert box_points[:, 2].max().item() <= 1.2 + 1e-5  # boxes at most 1.2 m tall
    centre = camera_centre(scene).float()
    horizontal = (box_points[:, :2] - centre[:2]).norm(dim=1)
    assert horizontal.min().item() >= 0.5  # free floor around the camera


def test_camera_is_inside_the_room_looking_along_the_long_axis_tilted_down():
    scene = make_boxroom(0, 640, 480)
    rotation = scene.viewmat[:3, :3].double()
    assert torch.allclose(rotation @ rotation.T, torch.eye(3, dtype=torch.float64), atol=1e-6)
    assert torch.linalg.det(rotation).item() == pytest.approx(1.0, abs=1e-6)
    assert torch.equal(scene.viewmat[3], torch.tensor([0.0, 0.0, 0.0, 1.0]))
    centre = camera_centre(scene)
    assert centre[2].item() == pytest.approx(1.5, abs=0.1)
    assert all(ROOM_MIN[i] < centre[i].item() < ROOM_MAX[i] for i in range(3))
    forward, down = rotation[2], rotation[1]  # camera axes in the world frame (OpenCV)
    assert forward[0].item() > 0.95  # along +x, the 6 m axis
    assert -0.35 < forward[2].item() < -0.05  # slight downward tilt
    assert down[2].item() < -0.9  # image y points at the floor


@pytest.mark.parametrize("width, height", [(640, 480), (101, 57)])
def test_intrinsics_follow_the_opencv_pixel_centre_convention(width, height):
    K = make_boxroom(0, width, height).K
    expected = torch.tensor(
        [[width / 2, 0.0, (width - 1) / 2], [0.0, width / 2, (height - 1) / 2], [0.0, 0.0, 1.0]]
    )
    assert torch.allclose(K, expected)


def test_a_good_fraction_projects_into_the_image_and_some_lie_behind():
    scene = make_boxroom(50_000, 320, 240)
    z, u, v = project(scene)
    visible = (
        (z > 0.01) & (u > -0.5) & (u < scene.width - 0.5) & (v > -0.5) & (v < scene.height - 0.5)
    )
    assert visible.double().mean().item() > 0.3
    assert (z < 0).double().mean().item() > 0.05  # culling gets work to do


@pytest.mark.parametrize("isotropic", [False, True])
@pytest.mark.parametrize("width", [320, 1200])
def test_median_projected_scale_is_about_two_pixels(isotropic, width):
    scene = make_boxroom(50_000, width, width * 3 // 4, 0, isotropic=isotropic)
    distance = (scene.means.double() - camera_centre(scene)).norm(dim=1, keepdim=True)
    projected_px = scene.scales.double() * scene.K[0, 0].double() / distance
    assert projected_px.median().item() == pytest.approx(2.0, rel=0.05)
    # log-normal jitter with sigma ~0.3, not a constant size
    assert 0.2 < projected_px.log().std().item() < 0.4


def test_zero_gaussians():
    scene = make_boxroom(0, 64, 48, 5)
    assert scene.means.shape == (0, 3)
    assert scene.quats.shape == (0, 4)
    assert scene.scales.shape == (0, 3)
    assert scene.opacities.shape == (0,)
    assert scene.colors.shape == (0, 3)
    assert scene.features.shape == (0, 5)
    assert torch.isfinite(scene.viewmat).all() and torch.isfinite(scene.K).all()


def test_zero_feature_channels():
    assert make_boxroom(100, 64, 48, 0).features.shape == (100, 0)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"n": -1}, "n"),
        ({"n": 2.5}, "n"),
        ({"n": True}, "n"),
        ({"width": 0}, "width"),
        ({"height": -3}, "height"),
        ({"width": 64.0}, "width"),
        ({"n_features": -1}, "n_features"),
        ({"dtype": torch.int32}, "dtype"),
    ],
)
def test_bad_arguments_raise_value_error_naming_them(kwargs, name):
    arguments = {"n": 10, "width": 64, "height": 48, **kwargs}
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        make_boxroom(**arguments)


def test_is_fast_enough_for_millions():
    import time

    start = time.perf_counter()
    make_boxroom(500_000, 640, 480, 0)
    assert time.perf_counter() - start < 3.0

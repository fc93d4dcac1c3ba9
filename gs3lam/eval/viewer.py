"""A web viewer of a run folder (viser, the `viewer` extra): the Gaussian map as splats,
the estimated trajectory with camera frustums and the ground truth aligned onto it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gs3lam.eval.trajectory import umeyama_alignment
from gs3lam.io.ply import SH_C0, read_ply
from gs3lam.io.tum import read_tum, rotmat_to_quat_xyzw

FRUSTUMS = 20  # camera frustums drawn along the trajectory, at most


def splats_from_ply(vertices: np.ndarray) -> dict[str, np.ndarray]:
    """3DGS PLY vertices -> centres [N, 3], covariances [N, 3, 3], rgb [N, 3], opacity [N, 1]."""
    centers = np.stack([vertices[a] for a in "xyz"], 1)
    scales = np.exp(np.stack([vertices[f"scale_{i}"] for i in range(3)], 1))
    q = np.stack([vertices[f"rot_{i}"] for i in range(4)], 1).astype(np.float64)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True).clip(min=1e-12)).T
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], 1).reshape(-1, 3, 3)  # fmt: skip
    cov = (R * scales[:, None, :] ** 2) @ R.transpose(0, 2, 1)
    rgb = np.stack([vertices[f"f_dc_{i}"] for i in range(3)], 1) * SH_C0 + 0.5
    opacity = 1.0 / (1.0 + np.exp(-vertices["opacity"].astype(np.float64)))
    return {
        "centers": centers.astype(np.float32),
        "covariances": cov.astype(np.float32),
        "rgbs": np.clip(rgb, 0, 1).astype(np.float32),
        "opacities": opacity[:, None].astype(np.float32),
    }


def _segments(c2w: np.ndarray) -> np.ndarray:
    """Polyline of camera centres as [N - 1, 2, 3] segments."""
    p = c2w[:, :3, 3]
    return np.stack([p[:-1], p[1:]], 1).astype(np.float32)


def serve(run_dir: str | Path, host: str = "127.0.0.1", port: int = 8080):
    """Starts a viser server showing the run; returns it (server.stop() ends it)."""
    import viser

    run_dir = Path(run_dir)
    for name in ("map.ply", "traj_est.tum"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"{run_dir / name} not found: not a gs3lam-run folder?")
    server = viser.ViserServer(host=host, port=port, verbose=False)
    maps = {"colour": "map.ply", "semantic classes": "map_semcolor.ply"}
    handles = {}
    for label, name in maps.items():
        if (run_dir / name).is_file():
            splats = splats_from_ply(read_ply(run_dir / name))
            handles[label] = server.scene.add_gaussian_splats(
                f"/map/{label.replace(' ', '_')}", **splats, visible=label == "colour"
            )
    _, est = read_tum(run_dir / "traj_est.tum")
    if len(est) >= 2:
        server.scene.add_line_segments("/trajectory/estimate", _segments(est), (255, 128, 0))
    if (run_dir / "traj_gt.tum").is_file():
        _, gt = read_tum(run_dir / "traj_gt.tum")
        if len(gt) == len(est) and len(gt) >= 2:  # drawn in the run's frame, like the ATE fit
            gt_in_run = np.linalg.inv(umeyama_alignment(est, gt)) @ gt
            server.scene.add_line_segments("/trajectory/ground_truth", _segments(gt_in_run),
                                           (40, 40, 40))  # fmt: skip
    for i in np.unique(np.linspace(0, len(est) - 1, min(FRUSTUMS, len(est))).astype(int)):
        x, y, z, w = rotmat_to_quat_xyzw(est[i][:3, :3])
        server.scene.add_camera_frustum(f"/cameras/{i:06d}", fov=1.0, aspect=4 / 3, scale=0.1,
                                        wxyz=(w, x, y, z), position=est[i][:3, 3])  # fmt: skip
    if len(handles) > 1:
        choice = server.gui.add_dropdown("map colours", tuple(handles), initial_value="colour")

        @choice.on_update
        def _(_event) -> None:
            for label, handle in handles.items():
                handle.visible = label == choice.value

    return server

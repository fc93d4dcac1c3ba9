"""A run resumed from a checkpoint ends exactly where the uninterrupted run ends (CPU).

Resumption restores the map, decoder, poses, keyframes, logs, scene radius and both random
generators; the CPU rasterizer reduces gradients in a fixed order, so the two runs must
agree bit for bit, not just closely.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import torch

import gs3lam.cli.run as cli
from gs3lam.datasets.demo import DemoScene
from gs3lam.io.checkpoint import load_checkpoint
from gs3lam.slam.system import Slam

from .helpers import CPU, assert_same_poses_and_map, demo_config

N_FRAMES = 5
# keyframe_every=2 so that RSKM draws keyframes (from the generator) on every frame.
OVERRIDES = ("mapping.first_frame_iterations=30", "tracking.iterations=8",
             "mapping.iterations=8", "mapping.keyframe_every=2")  # fmt: skip


def new_slam() -> Slam:
    # A fresh scene object too: nothing cached in the first run's sequence may leak over.
    scene = DemoScene(num_frames=N_FRAMES, width=64, height=48)
    return Slam(demo_config(*OVERRIDES), scene, CPU)


def through_disk(state: dict) -> dict:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=False)


@pytest.fixture(scope="module")
def straight() -> Slam:
    slam = new_slam()
    slam.run()
    return slam


def assert_same_run(a: Slam, b: Slam) -> None:
    sa, sb = a.state, b.state
    assert len(sa.poses) == N_FRAMES
    assert all(pa.dtype == pb.dtype == torch.float64 for pa, pb in zip(sa.poses, sb.poses))
    assert_same_poses_and_map(a, b)
    for name, value in sa.decoder.state_dict().items():
        assert torch.equal(value, sb.decoder.state_dict()[name]), f"decoder {name}"
    assert sa.keyframe_ids == sb.keyframe_ids
    assert sa.scene_radius == sb.scene_radius
    assert torch.equal(sa.generator.get_state(), sb.generator.get_state())
    strip = lambda logs: [(x.index, x.tracking_loss, x.mapping_loss, x.gaussians, x.added,  # noqa: E731
                           x.pruned) for x in logs]  # fmt: skip
    # Frame 0 has no tracking loss (NaN): compare as arrays with NaN == NaN.
    assert np.array_equal(np.array(strip(sa.logs), dtype=float),
                          np.array(strip(sb.logs), dtype=float), equal_nan=True)  # fmt: skip


def test_a_repeated_run_is_identical(straight):
    """The premise: two uninterrupted runs agree exactly."""
    again = new_slam()
    again.run()
    assert_same_run(straight, again)


@pytest.mark.parametrize("interrupted_after", [1, 3])
def test_resumed_run_equals_the_uninterrupted_one(straight, interrupted_after):
    first = new_slam()
    for _ in range(interrupted_after):
        first.step()
    state = through_disk(first.state_dict())
    del first
    torch.manual_seed(12345)  # a new process would not have the old global RNG state

    resumed = new_slam()
    resumed.load_state_dict(state)
    assert resumed.state.next_frame == interrupted_after
    resumed.run()

    assert_same_run(straight, resumed)


def test_resume_before_the_first_frame(straight):
    resumed = new_slam()
    resumed.load_state_dict(through_disk(new_slam().state_dict()))
    resumed.run()
    assert_same_run(straight, resumed)


def test_bad_checkpoint_version_is_refused():
    slam = new_slam()
    state = slam.state_dict()
    state["version"] = 99
    with pytest.raises(ValueError, match="version"):
        slam.load_state_dict(state)


# --- through gs3lam-run --resume ---------------------------------------------------------------

CLI_OVERRIDES = ["data.last_frame=3", "mapping.first_frame_iterations=10", "tracking.iterations=3",
                 "mapping.iterations=3", "mapping.keyframe_every=2", "run.checkpoint_every=1",
                 "eval.every=1"]  # fmt: skip


def cli_run(out: Path) -> int:
    argv = ["--config", "demo", "--output", str(out), "--device", "cpu", "--no-progress"]
    return cli.main(argv + CLI_OVERRIDES)


def test_cli_resume_after_a_crash_matches_the_uninterrupted_run(tmp_path, monkeypatch):
    straight_dir, crashed_dir = tmp_path / "straight", tmp_path / "crashed"
    assert cli_run(straight_dir) == 0

    # Crash in the middle of frame 2 (frames 0 and 1 are done and checkpointed).
    step = Slam.step

    def crashing_step(self):
        if self.state.next_frame == 2:
            raise RuntimeError("simulated crash")
        return step(self)

    monkeypatch.setattr(Slam, "step", crashing_step)
    with pytest.raises(RuntimeError, match="simulated crash"):
        cli_run(crashed_dir)
    monkeypatch.undo()
    assert load_checkpoint(crashed_dir / "checkpoint")["next_frame"] == 2
    assert not (crashed_dir / "traj_est.tum").exists()

    assert cli.main(["--resume", str(crashed_dir), "--no-progress"]) == 0

    a = load_checkpoint(straight_dir / "checkpoint")
    b = load_checkpoint(crashed_dir / "checkpoint")
    assert a["next_frame"] == b["next_frame"] == 4
    assert all(torch.equal(p, q) for p, q in zip(a["poses"], b["poses"], strict=True))
    for name, value in a["field"].items():
        assert torch.equal(value, b["field"][name]), name
    for name in ("traj_est.tum", "traj_gt.tum", "map.ply", "map_semantic.npz"):
        assert (straight_dir / name).read_bytes() == (crashed_dir / name).read_bytes(), name

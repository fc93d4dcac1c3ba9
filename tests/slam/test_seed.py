"""run.seed drives every random draw of a run: the same seed repeats a CPU run to the bit,
another seed gives another run (other initial features and decoder, other keyframe draws)."""

from __future__ import annotations

import torch

from gs3lam.slam.system import Slam

from .helpers import assert_same_poses_and_map, finished_demo_run

# keyframe_every=1 so that RSKM draws keyframes (from the seeded generator) on every frame.
OVERRIDES = ("mapping.first_frame_iterations=20", "tracking.iterations=6",
             "mapping.iterations=6", "mapping.keyframe_every=1")  # fmt: skip


def run_with_seed(seed: int) -> Slam:
    return finished_demo_run(3, *OVERRIDES, f"run.seed={seed}")


def test_the_seed_decides_the_run():
    a, again, other = run_with_seed(3), run_with_seed(3), run_with_seed(4)
    assert len(a.state.poses) == 3
    assert_same_poses_and_map(a, again)

    features = a.state.field.params["features"]
    other_features = other.state.field.params["features"]
    assert features.shape != other_features.shape or not torch.equal(features, other_features)
    decoder, other_decoder = a.state.decoder.state_dict(), other.state.decoder.state_dict()
    assert any(not torch.equal(decoder[k], other_decoder[k]) for k in decoder)
    assert any(not torch.equal(pa, pb) for pa, pb in zip(a.state.poses[1:], other.state.poses[1:]))

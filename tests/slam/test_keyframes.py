"""Which frame each mapping iteration optimises (paper §3.3).

RSKM (Eq. 13): iteration i uses the current frame (-1) exactly when i mod t_opt = 0, else a
keyframe drawn uniformly from the whole history. LCKM (SplaTAM-style baseline): the
keyframes whose view overlaps the current frame's back-projected pixels, most overlapping
first, and never one that looks away.
"""

from __future__ import annotations

import pytest
import torch

from gs3lam.slam.keyframes import Keyframe, covisible_keyframes, lckm_choice, rskm_choice

from .helpers import demo_scene, frame_tensors, rotation_about

# Upper 0.1% points of the chi-square distribution (no scipy here).
CHI2_999 = {4: 18.467, 6: 22.458}


def chi_square(counts: list[int]) -> float:
    expected = sum(counts) / len(counts)
    return sum((c - expected) ** 2 / expected for c in counts)


# --- RSKM ------------------------------------------------------------------------------------


@pytest.mark.parametrize("t_opt", [1, 3, 5])
def test_rskm_uses_the_current_frame_exactly_on_multiples_of_t_opt(t_opt):
    gen = torch.Generator().manual_seed(0)
    for it in range(200):
        choice = rskm_choice(it, t_opt, 4, gen)
        if it % t_opt == 0:
            assert choice == -1, it
        else:
            assert 0 <= choice < 4, (it, choice)


def test_rskm_without_keyframes_always_uses_the_current_frame():
    gen = torch.Generator().manual_seed(0)
    assert all(rskm_choice(it, 5, 0, gen) == -1 for it in range(50))


def test_rskm_draws_keyframes_uniformly_over_the_whole_history():
    n_keyframes, t_opt = 7, 5
    gen = torch.Generator().manual_seed(1234)
    counts = [0] * n_keyframes
    for it in range(17500):  # 14000 draws off the multiples of t_opt
        choice = rskm_choice(it, t_opt, n_keyframes, gen)
        if it % t_opt == 0:
            assert choice == -1
            continue
        assert choice != -1
        counts[choice] += 1
    assert sum(counts) == 14000
    assert min(counts) > 0  # the first and the oldest keyframes are drawn too
    assert chi_square(counts) < CHI2_999[n_keyframes - 1], counts


def test_rskm_is_reproducible_from_the_generator_state():
    a = torch.Generator().manual_seed(7)
    b = torch.Generator().manual_seed(7)
    assert [rskm_choice(i, 5, 9, a) for i in range(100)] == [
        rskm_choice(i, 5, 9, b) for i in range(100)
    ]


# --- LCKM ------------------------------------------------------------------------------------


def turned(c2w: torch.Tensor, degrees: float) -> torch.Tensor:
    """The same camera turned about its own vertical (y, down) axis."""
    out = c2w.clone()
    out[:3, :3] = c2w[:3, :3] @ rotation_about([0.0, 1.0, 0.0], degrees)
    return out


@pytest.fixture(scope="module")
def current():
    return frame_tensors(demo_scene(1, 64, 48), 0)


def keyframes_looking(current, degrees: list[float]) -> list[Keyframe]:
    return [Keyframe(current, turned(current.gt_c2w, d)) for d in degrees]


def test_lckm_ranks_keyframes_by_overlap_and_drops_those_looking_away(current):
    # Listed out of order: away (180), half-turned (45), same view (0), slightly turned (20),
    # turned past the field of view (90: about 58 degrees wide).
    kfs = keyframes_looking(current, [180.0, 45.0, 0.0, 20.0, 90.0])
    gen = torch.Generator().manual_seed(0)
    window = covisible_keyframes(current, current.gt_c2w, kfs, 10, gen, samples=800)
    assert window == [2, 3, 1]
    gen = torch.Generator().manual_seed(0)
    assert covisible_keyframes(current, current.gt_c2w, kfs, 2, gen, samples=800) == [2, 3]


def test_lckm_with_only_keyframes_looking_away_is_empty(current):
    kfs = keyframes_looking(current, [180.0, 120.0, -100.0])
    gen = torch.Generator().manual_seed(0)
    assert covisible_keyframes(current, current.gt_c2w, kfs, 5, gen) == []
    assert covisible_keyframes(current, current.gt_c2w, [], 5, gen) == []


def test_lckm_choice_is_uniform_over_current_frame_and_window():
    window = [4, 0, 9, 2]
    gen = torch.Generator().manual_seed(99)
    draws = [lckm_choice(window, gen) for _ in range(10000)]
    allowed = [-1, *window]
    assert set(draws) == set(allowed)
    counts = [draws.count(c) for c in allowed]
    assert chi_square(counts) < CHI2_999[len(allowed) - 1], counts
    gen = torch.Generator().manual_seed(0)
    assert all(lckm_choice([], gen) == -1 for _ in range(20))

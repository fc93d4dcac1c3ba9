"""The ablation switches (config.ABLATIONS) change what the SLAM stages compute, not only the
config: each reaches its stage's settings and nothing else there, and the loss terms they
switch off are really left out."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from gs3lam.config import ABLATIONS
from gs3lam.slam.losses import depth_adaptive_scale_regularization
from gs3lam.slam.mapping import mapping_loss
from gs3lam.slam.pose import invert_rigid
from gs3lam.slam.render import render_field
from gs3lam.slam.settings import expansion_settings, mapping_settings, tracking_settings
from gs3lam.slam.system import Slam
from gs3lam.slam.tracking import observed_mask, tracking_loss

from .helpers import CPU, demo_config, demo_scene, frame_tensors, left_half_field

W, H = 64, 48

# What each switch must change in the stages' settings: (stage, field) -> ablated value.
EXPECTED = {
    "no_observed_mask": {("tracking", "use_observed_mask"): False},
    "no_unobserved_mask": {("expansion", "use_unobserved_mask"): False},
    "no_dsr": {("mapping", "dsr"): False},
    "lckm": {("mapping", "keyframe_strategy"): "lckm"},
    "no_semantics": {("tracking", "weight_semantic"): 0.0, ("mapping", "weight_semantic"): 0.0},
}


def stage_settings(cfg) -> dict[str, dict]:
    return {
        "tracking": dataclasses.asdict(tracking_settings(cfg)),
        "expansion": dataclasses.asdict(expansion_settings(cfg)),
        "mapping": dataclasses.asdict(mapping_settings(cfg)),
    }


def changed(before: dict[str, dict], after: dict[str, dict]) -> dict:
    return {(stage, key): value for stage, fields in after.items()
            for key, value in fields.items() if before[stage][key] != value}  # fmt: skip


def test_the_expected_switches_are_the_ablations():
    assert set(EXPECTED) == set(ABLATIONS)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_each_ablation_changes_only_its_own_stage_setting(name):
    default = stage_settings(demo_config())
    ablated = stage_settings(demo_config(*ABLATIONS[name]))
    assert changed(default, ablated) == EXPECTED[name]


def test_no_semantics_drops_the_labels_and_the_decoder():
    scene = demo_scene(1, W, H)
    assert scene.num_classes > 0  # the scene has labels: the switch, not the data, turns off
    on = Slam(demo_config("mapping.first_frame_iterations=2"), scene, CPU)
    off = Slam(demo_config("mapping.first_frame_iterations=2", *ABLATIONS["no_semantics"]),
               scene, CPU)  # fmt: skip
    on.step()
    off.step()
    assert on.semantic and on.frame(0).labels is not None and on.state.decoder is not None
    assert not off.semantic and off.frame(0).labels is None and off.state.decoder is None


@pytest.fixture(scope="module")
def frame():
    return frame_tensors(demo_scene(1, W, H), 0)


def test_no_dsr_leaves_out_exactly_the_dsr_term(frame):
    field = left_half_field(frame)
    with torch.no_grad():  # scales spread over a wide range, so some leave the DSR band
        field.params["log_scales"].add_(torch.linspace(-2.0, 2.0, field.num_gaussians)[:, None])
    on = mapping_settings(demo_config())
    off = mapping_settings(demo_config(*ABLATIONS["no_dsr"]))
    with torch.no_grad():
        loss_on = mapping_loss(field, None, frame, frame.gt_c2w, on, None).loss
        loss_off = mapping_loss(field, None, frame, frame.gt_c2w, off, None).loss
        dsr = depth_adaptive_scale_regularization(field.render_inputs()["scales"],
                                                  on.dsr_weight_big, on.dsr_weight_small,
                                                  on.dsr_band_sigmas)  # fmt: skip
    assert float(dsr) > 0
    assert float(loss_on - loss_off) == pytest.approx(float(dsr), rel=1e-5)


def test_no_observed_mask_tracks_on_the_unmapped_pixels_too(frame):
    """Tracking's loss is the per-pixel error summed over M_obs: with the alpha test there,
    over the mapped half; without it, over the valid pixels the depth-outlier test keeps."""
    field = left_half_field(frame)
    viewmat = invert_rigid(frame.gt_c2w).float()
    with torch.no_grad():
        r = render_field(field, viewmat, frame.K, W, H, semantics=False)
    depth_error = (r.depth - frame.depth).abs()
    s_on = tracking_settings(demo_config())
    s_off = tracking_settings(demo_config(*ABLATIONS["no_observed_mask"]))
    per_pixel = s_on.weight_color * (r.color - frame.rgb).abs().sum(-1) + (
        s_on.weight_depth * depth_error)  # fmt: skip

    losses, masks = [], []
    for s in (s_on, s_off):
        mask = observed_mask(r.alpha, r.depth, frame.depth, s.tau_obs, s.depth_outlier_factor,
                             s.use_observed_mask)  # fmt: skip
        with torch.no_grad():
            loss = tracking_loss(field, None, frame, viewmat, s, None).loss
        assert float(loss) == pytest.approx(float(per_pixel[mask].sum()), rel=1e-5)
        losses.append(float(loss))
        masks.append(mask)
    on, off = masks
    assert not (on & ~off).any()  # the switch only widens M_obs ...
    assert int(off.sum()) > int(on.sum()) + W * H // 8  # ... by much of the unmapped half
    assert losses[1] > losses[0]

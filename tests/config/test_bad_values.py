"""Every configuration key refuses a value of the wrong type, every range rule refuses an
out-of-range value, and unknown keys suggest the closest: each is one line through
gs3lam-run (exit 2) that starts with the override and names the full dotted key."""

from __future__ import annotations

import typing

import pytest

import gs3lam.cli.run as cli
from gs3lam.config import ConfigError, iter_schema, load_config
from gs3lam.config.loader import _is_str_type


def wrong_value(tp) -> str | None:
    """An override value that `tp` must refuse (None for text fields, which take any text)."""
    if _is_str_type(tp):
        return None
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Union:
        return wrong_value(next(a for a in args if a is not type(None)))
    if tp is bool:
        return "3"
    if origin is typing.Literal:
        return "no_such_choice"
    return "abc"  # int, float, tuple: text is never one of them


LEAVES = [(f.key, wrong_value(f.type)) for f in iter_schema() if not f.is_section]
WRONG_TYPES = [(key, value) for key, value in LEAVES if value is not None]


def one_line_error(override: str) -> str:
    with pytest.raises(ConfigError) as exc:
        load_config("demo", [override])
    msg = str(exc.value)
    assert "\n" not in msg, msg
    return msg


@pytest.mark.parametrize("key, value", WRONG_TYPES)
def test_every_key_refuses_a_wrong_type(key, value):
    msg = one_line_error(f"{key}={value}")
    assert f"{key} must be" in msg and f"got {value}" in msg.replace("'", ""), msg


def test_the_wrong_type_cases_cover_the_schema():
    text_keys = [key for key, value in LEAVES if value is None]
    assert len(WRONG_TYPES) >= 60, len(WRONG_TYPES)
    paths = {"data.root", "data.camera", "data.label_map", "data.label_dir", "run.output_dir"}
    assert set(text_keys) <= paths | {"run.device"}, text_keys


# One case per range rule of the schema (gs3lam/config/schema.py, the _validate methods).
OUT_OF_RANGE = [
    ("data.first_frame=-1", ">= 0"),
    ("data.last_frame=-2", "-1 or >= first_frame"),
    ("data.stride=0", ">= 1"),
    ("data.depth_scale=0", "> 0"),
    ("data.depth_trunc=-1", "> 0"),
    ("data.resize=[0,10]", "both > 0"),
    ("model.n_features=-1", ">= 0"),
    ("model.max_gaussians=-5", ">= 0"),
    ("model.init_opacity_logit=inf", "finite"),
    ("model.init_scale_factor=0", "> 0"),
    ("model.feature_init_range=[1,-1]", "low <= high"),
    ("semantics.num_classes=1", ">= 2"),
    ("tracking.iterations=-1", ">= 0"),
    ("tracking.lr_rotation=-1e-3", ">= 0"),
    ("tracking.weight_depth=-1", ">= 0"),
    ("tracking.tau_obs=1.01", "in [0, 1]"),
    ("tracking.depth_outlier_factor=0", "> 0"),
    ("tracking.lost_loss_ratio=1", "0 (off) or > 1"),
    ("tracking.lost_history=0", ">= 1"),
    ("tracking.stop_tolerance=1", "in [0, 1)"),
    ("tracking.stop_tolerance=-0.1", "in [0, 1)"),
    ("tracking.stop_window=0", ">= 1"),
    ("expansion.tau_unobs=-0.1", "in [0, 1]"),
    ("expansion.depth_error_factor=-50", "> 0"),
    ("expansion.random_fraction=0", "in (0, 1]"),
    ("mapping.iterations=-1", ">= 0"),
    ("mapping.first_frame_iterations=-1", ">= 0"),
    ("mapping.lr_opacity=-0.05", ">= 0"),
    ("mapping.weight_semantic=-0.01", ">= 0"),
    ("mapping.dsr_weight_big=-1", ">= 0"),
    ("mapping.ssim_weight=2", "in [0, 1]"),
    ("mapping.ssim_window=10", "odd and >= 1"),
    ("mapping.ssim_sigma=0", "> 0"),
    ("mapping.dsr_sigma_band=-2", "> 0"),
    ("mapping.keyframe_every=0", ">= 1"),
    ("mapping.t_opt=0", ">= 1"),
    ("mapping.lckm_window=0", ">= 1"),
    ("mapping.lckm_sample_pixels=0", ">= 1"),
    ("mapping.prune_iterations=[0,-20]", "a list of steps >= 0"),
    ("mapping.prune_min_opacity=1.5", "in [0, 1]"),
    ("mapping.prune_max_scale_ratio=0", "> 0"),
    ("mapping.prune_min_scale_ratio=-0.1", ">= 0"),
    ("mapping.prune_min_scale_ratio=0.5", "> mapping.prune_min_scale_ratio"),
    ("mapping.scene_radius_depth_ratio=0", "> 0"),
    ("run.device=gpu", "'auto', 'cpu', 'cuda' or 'cuda:N'"),
    ("run.seed=-1", "in [0, 2**32)"),
    ("run.output_dir=", "a non-empty path"),
    ("run.checkpoint_every=-1", ">= 0"),
    ("eval.every=0", ">= 1"),
    ("model.n_features=0", ">= 1 when semantics.enabled"),
]


@pytest.mark.parametrize("override, expectation", OUT_OF_RANGE)
def test_out_of_range_values(override, expectation):
    key = override.split("=")[0]
    if override == "mapping.prune_min_scale_ratio=0.5":
        key = "mapping.prune_max_scale_ratio"  # the pair's rule names the bound it breaks
    msg = one_line_error(override)
    assert key in msg and expectation in msg, msg


SECTIONS = sorted({f.key.split(".")[0] for f in iter_schema() if f.is_section})


@pytest.mark.parametrize("section", SECTIONS)
def test_a_misspelt_key_in_every_section_suggests_the_right_one(section):
    first = next(f.key for f in iter_schema() if f.key.startswith(section + ".") and
                 not f.is_section)  # fmt: skip
    typo = first[:-1]  # drop the last letter
    with pytest.raises(ConfigError) as exc:
        load_config("demo", [f"{typo}=1"])
    msg = str(exc.value)
    assert "\n" not in msg and typo in msg and first in msg, msg


@pytest.mark.parametrize(
    "override", ["trackingg.iterations=1", "nonsense=1", "tracking.iterations.deeper=1"]
)
def test_unknown_top_level_and_nested_keys(override):
    with pytest.raises(ConfigError) as exc:
        load_config("demo", [override])
    msg = str(exc.value)
    assert "\n" not in msg and override in msg, msg
    if "deeper" in override:
        assert "tracking.iterations is a value, not a section" in msg


@pytest.mark.parametrize("override", ["tracking.lost_loss_ratio=-2", "data.stride=abc"])
def test_through_gs3lam_run_it_is_one_line_and_exit_2(override, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["--config", "demo", override]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("gs3lam-run: error: "), err
    assert override.split("=")[0] in err
    assert not any(tmp_path.iterdir())  # refused before anything was written

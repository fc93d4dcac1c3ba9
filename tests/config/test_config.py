"""The run configuration: schema defaults, YAML loading, inheritance, overrides, errors."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest
import yaml

from gs3lam.config import (
    ABLATIONS,
    PACKAGED_CONFIG_DIR,
    Config,
    ConfigError,
    MappingConfig,
    TrackingConfig,
    config_from_dict,
    config_to_dict,
    dump_config,
    iter_schema,
    load_config,
    packaged_configs,
    parse_override,
)

REPO_ROOT = Path(__file__).resolve().parents[2]


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


# --- defaults -------------------------------------------------------------------------------


def test_defaults_are_the_papers_values():
    c = Config()
    # SG-Field (DESIGN §4)
    assert c.model.isotropic is True
    assert c.model.n_features == 16
    assert c.model.init_opacity_logit == 0.0
    assert c.model.feature_init_range == pytest.approx((-1.7724538509, 1.7724538509))
    assert c.semantics.enabled is True and c.semantics.normalize_ce is True
    # tracking (supp. C.1, Eq. 21)
    t = c.tracking
    assert (t.iterations, t.lr_rotation, t.lr_translation) == (40, 4e-4, 2e-3)
    assert (t.weight_color, t.weight_depth, t.weight_semantic) == (0.5, 1.0, 0.001)
    assert (t.tau_obs, t.depth_outlier_factor) == (0.99, 10.0)
    assert t.use_observed_mask and t.constant_velocity and t.keep_best_pose
    # expansion (Eq. 11)
    e = c.expansion
    assert e.enabled and e.use_unobserved_mask
    assert (e.tau_unobs, e.depth_error_factor) == (0.1, 50.0)
    # mapping (supp. C.1, Eq. 12, 13, 15, 18)
    m = c.mapping
    assert (m.iterations, m.first_frame_iterations) == (60, 1000)
    assert (m.lr_means, m.lr_color, m.lr_rotation, m.lr_opacity) == (1e-4, 2.5e-3, 1e-3, 0.05)
    assert (m.lr_scale, m.lr_feature, m.lr_decoder) == (1e-3, 2.5e-3, 5e-4)
    assert (m.weight_color, m.weight_depth, m.weight_semantic) == (0.5, 1.0, 0.01)
    assert (m.ssim_weight, m.ssim_window) == (0.2, 11)
    assert m.use_dsr and (m.dsr_weight_big, m.dsr_weight_small, m.dsr_sigma_band) == (
        0.01,
        0.001,
        2.0,
    )
    assert (m.keyframe_strategy, m.keyframe_every, m.t_opt) == ("rskm", 5, 5)
    assert m.use_pruning and m.prune_iterations == (0, 20)
    assert (m.prune_min_opacity, m.prune_max_scale_ratio, m.prune_min_scale_ratio) == (
        0.005,
        0.1,
        0.001,
    )
    # run
    assert (c.run.device, c.run.seed, c.run.progress) == ("auto", 0, True)


def test_every_field_has_help_and_the_schema_lists_all_leaves():
    infos = list(iter_schema())
    assert all(info.help for info in infos)
    assert all(isinstance(info.paper, str) for info in infos)
    keys = {info.key for info in infos}
    assert {"tracking.iterations", "mapping.lr_decoder", "data.resize", "run.seed"} <= keys
    leaves = {i.key for i in infos if not i.is_section}
    flat = config_to_dict(Config())
    assert leaves == {f"{s}.{k}" for s, sec in flat.items() for k in sec}


def test_config_is_frozen_and_hashable():
    c = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.tracking.iterations = 3  # type: ignore[misc]
    assert hash(c) == hash(Config())


# --- direct construction validates too ------------------------------------------------------


def test_range_error_names_the_dotted_key():
    with pytest.raises(ValueError, match=r"^tracking\.iterations must be >= 0, got -3$"):
        TrackingConfig(iterations=-3)


def test_int_is_accepted_for_float_fields_and_becomes_float():
    m = MappingConfig(lr_opacity=1)
    assert m.lr_opacity == 1.0 and isinstance(m.lr_opacity, float)


def test_replace_revalidates():
    with pytest.raises(ConfigError, match=r"mapping\.ssim_window must be odd"):
        dataclasses.replace(MappingConfig(), ssim_window=10)


# --- overrides ------------------------------------------------------------------------------


def test_overrides_of_every_type():
    c = load_config(
        "demo",
        [
            "tracking.iterations=40",  # int
            "mapping.lr_means=2e-4",  # float (a string under YAML 1.1)
            "tracking.tau_obs=1",  # int for a float field
            "semantics.enabled=false",  # bool
            "mapping.keyframe_strategy=lckm",  # enum
            "data.root=/x/y",  # path
            "data.resize=[320,240]",  # list -> tuple
            "data.depth_scale=1000",  # optional float
            "data.depth_trunc=null",  # optional back to null
            "mapping.prune_iterations=[0, 10, 20]",  # variable-length tuple
            "run.device=cuda:1",
            "data.dataset=7scenes",
        ],
    )
    assert c.tracking.iterations == 40
    assert c.mapping.lr_means == 2e-4
    assert c.tracking.tau_obs == 1.0 and isinstance(c.tracking.tau_obs, float)
    assert c.semantics.enabled is False
    assert c.mapping.keyframe_strategy == "lckm"
    assert c.data.root == "/x/y"
    assert c.data.resize == (320, 240)
    assert c.data.depth_scale == 1000.0 and c.data.depth_trunc is None
    assert c.mapping.prune_iterations == (0, 10, 20)
    assert c.run.device == "cuda:1"
    assert c.data.dataset == "7scenes"


def test_later_override_wins_and_sections_merge():
    c = load_config("demo", ["tracking.iterations=1", "tracking={iterations: 7, tau_obs: 0.5}"])
    assert c.tracking.iterations == 7 and c.tracking.tau_obs == 0.5
    assert c.tracking.lr_rotation == 4e-4  # untouched sibling survives the section merge


def test_string_field_takes_unquoted_text_verbatim():
    assert load_config("demo", ["data.root=2024"]).data.root == "2024"


def test_parse_override():
    assert parse_override("a.b=[1, 2]") == ("a.b", [1, 2])
    assert parse_override("a.b=") == ("a.b", None)
    for bad in ("tracking.iterations", "=3", "a..b=1"):
        with pytest.raises(ValueError, match="key.sub=value"):
            parse_override(bad)


# --- unknown keys ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "override, suggestion",
    [
        ("tracking.iteration=3", "tracking.iterations"),
        ("tracking.tau_unobs=0.3", "expansion.tau_unobs"),  # right key, wrong section
        ("mapping.lr.means=1e-4", "mapping.lr_means"),  # nested spelling of a flat key
        ("mapping.keyframes.strategy=lckm", "mapping.keyframe_strategy"),
        ("run.output=/x", "run.output_dir"),
        ("semantic.enabled=false", "semantics"),
    ],
)
def test_unknown_override_key_suggests_the_closest(override, suggestion):
    with pytest.raises(ValueError, match="unknown config key") as info:
        load_config("demo", [override])
    assert re.search(r"did you mean [^?]*\b" + re.escape(suggestion) + r"\b", str(info.value))
    assert f"override {override!r}" in str(info.value)


def test_suggestions_are_only_the_near_best():
    with pytest.raises(ValueError) as info:
        load_config("demo", ["mapping.keyframes.strategy=lckm"])
    assert str(info.value).endswith("; did you mean mapping.keyframe_strategy?")


def test_unknown_key_without_close_match_lists_the_section():
    with pytest.raises(ValueError, match="valid keys here: data.dataset, data.root"):
        load_config("demo", ["data.xyzzy=1"])


def test_unknown_key_in_file_names_the_file_and_suggests(tmp_path):
    path = write(tmp_path / "mine.yaml", "inherit_from: demo\nmapping:\n  lr_mean: 1.0e-4\n")
    with pytest.raises(ValueError) as info:
        load_config(path)
    msg = str(info.value)
    assert "mapping.lr_mean" in msg and "mine.yaml" in msg and "mapping.lr_means" in msg


def test_unknown_key_in_a_parent_file_names_the_parent(tmp_path):
    write(tmp_path / "base.yaml", "tracking:\n  iters: 3\n")
    path = write(tmp_path / "child.yaml", "inherit_from: base\n")
    with pytest.raises(ValueError, match=r"base\.yaml.*tracking\.iterations"):
        load_config(path)


def test_unknown_key_in_dict():
    with pytest.raises(ValueError, match="model.n_features"):
        config_from_dict({"model": {"n_feature": 8}})


# --- bad values and types -------------------------------------------------------------------


@pytest.mark.parametrize(
    "override, pattern",
    [
        ("tracking.iterations=abc", r"tracking\.iterations must be an integer, got 'abc'"),
        ("tracking.iterations=1.5", r"tracking\.iterations must be an integer"),
        ("tracking.iterations=-3", r"tracking\.iterations must be >= 0, got -3"),
        ("run.progress=1", r"run\.progress must be a boolean"),
        ("semantics.enabled=off_please", r"semantics\.enabled must be a boolean"),
        ("mapping.lr_means=fast", r"mapping\.lr_means must be a number"),
        ("mapping.lr_means=nan", r"mapping\.lr_means must be >= 0"),
        ("mapping.keyframe_strategy=lckn", r"must be one of 'rskm', 'lckm'.*did you mean 'lckm'"),
        ("data.resize=[320]", r"data\.resize must be null or a list of 2 integers"),
        ("data.resize=[320, 0]", r"data\.resize must be \[width, height\] with both > 0"),
        ("tracking.tau_obs=1.5", r"tracking\.tau_obs must be in \[0, 1\]"),
        ("run.device=gpu", r"run\.device must be 'auto', 'cpu', 'cuda' or 'cuda:N'"),
        ("data.last_frame=-5", r"data\.last_frame must be -1 or >= first_frame"),
        ("model.n_features=0", r"model\.n_features must be >= 1 when semantics\.enabled"),
        ("tracking=5", r"tracking must be a mapping"),
    ],
)
def test_bad_override_values(override, pattern):
    with pytest.raises(ValueError, match=pattern) as info:
        load_config("demo", [override])
    assert override in str(info.value)  # says where the value came from


def test_no_semantics_allows_zero_features():
    c = load_config("demo", ["semantics.enabled=false", "model.n_features=0"])
    assert c.model.n_features == 0


def test_bad_value_in_file_names_the_file(tmp_path):
    path = write(tmp_path / "bad.yaml", "inherit_from: replica\nmapping:\n  t_opt: 0\n")
    with pytest.raises(
        ValueError, match=r"mapping\.t_opt must be >= 1, got 0 \(set in .*bad\.yaml"
    ):
        load_config(path)


def test_malformed_files(tmp_path):
    with pytest.raises(ValueError, match=r"broken\.yaml: not valid YAML"):
        load_config(write(tmp_path / "broken.yaml", "tracking: [1, 2\n"))
    with pytest.raises(ValueError, match=r"list\.yaml: a config file must be a mapping"):
        load_config(write(tmp_path / "list.yaml", "- 1\n- 2\n"))
    with pytest.raises(ValueError, match=r"inherit_from must be a file path or a config name"):
        load_config(write(tmp_path / "num.yaml", "inherit_from: 3\n"))


def test_empty_file_and_empty_section_give_defaults(tmp_path):
    assert load_config(write(tmp_path / "empty.yaml", "# nothing\n")) == Config()
    assert load_config(write(tmp_path / "sec.yaml", "tracking:\n")) == Config()


# --- inheritance ----------------------------------------------------------------------------


def test_inherit_chain_deep_merges_in_order(tmp_path):
    write(tmp_path / "a.yaml", "tracking:\n  iterations: 1\n  tau_obs: 0.5\nrun:\n  seed: 7\n")
    write(tmp_path / "sub" / "b.yaml", "inherit_from: ../a.yaml\ntracking:\n  iterations: 2\n")
    c_path = write(tmp_path / "sub" / "c.yaml", "inherit_from: b\nrun:\n  seed: 9\n")
    c = load_config(c_path)
    assert c.tracking.iterations == 2  # b over a
    assert c.tracking.tau_obs == 0.5  # from a, not lost by b's partial tracking section
    assert c.run.seed == 9  # c over a
    assert c.mapping == MappingConfig()  # untouched sections keep defaults
    assert load_config(c_path, ["run.seed=3"]).run.seed == 3  # overrides come last


def test_inherit_bare_name_falls_back_to_packaged(tmp_path):
    path = write(tmp_path / "mine.yaml", "inherit_from: scannet\nmapping:\n  iterations: 5\n")
    c = load_config(path)
    assert (c.data.dataset, c.tracking.iterations, c.mapping.iterations) == ("scannet", 100, 5)


def test_inherit_bare_name_prefers_a_sibling_file(tmp_path):
    write(tmp_path / "replica.yaml", "tracking:\n  iterations: 3\n")
    c = load_config(write(tmp_path / "child.yaml", "inherit_from: replica\n"))
    assert c.tracking.iterations == 3 and c.data.dataset == "demo"


def test_inherit_cycle_is_detected(tmp_path):
    write(tmp_path / "a.yaml", "inherit_from: b.yaml\n")
    write(tmp_path / "b.yaml", "inherit_from: a\n")
    with pytest.raises(
        ValueError, match=r"inherit_from cycle: .*a\.yaml -> .*b\.yaml -> .*a\.yaml"
    ):
        load_config(tmp_path / "a.yaml")
    with pytest.raises(ValueError, match="inherit_from cycle"):
        load_config(write(tmp_path / "self.yaml", "inherit_from: self\n"))


def test_missing_parent_names_the_including_file(tmp_path):
    path = write(tmp_path / "orphan.yaml", "inherit_from: nowhere/base.yaml\n")
    with pytest.raises(FileNotFoundError, match=r"orphan\.yaml: inherit_from 'nowhere/base\.yaml'"):
        load_config(path)


def test_inherit_from_is_only_top_level(tmp_path):
    with pytest.raises(ValueError, match="unknown config key 'tracking.inherit_from'"):
        load_config(write(tmp_path / "x.yaml", "tracking:\n  inherit_from: demo\n"))
    with pytest.raises(ValueError, match="cannot be overridden"):
        load_config("demo", ["inherit_from=replica"])


# --- resolution of names and paths ----------------------------------------------------------


def test_bare_name_is_the_packaged_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # works outside the checkout
    assert load_config("demo") == load_config(PACKAGED_CONFIG_DIR / "demo.yaml")
    assert load_config("replica_office0").data.root == "data/Replica/office0"


def test_unknown_bare_name_suggests(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"no config named 'replca'; did you mean replica"):
        load_config("replca")
    with pytest.raises(FileNotFoundError, match=r"not found: demo\.yaml.*--config demo"):
        load_config("demo.yaml")  # a path, and there is no such file here


def test_relative_path_is_from_the_working_directory(tmp_path, monkeypatch):
    write(tmp_path / "cfgs" / "x.yaml", "run:\n  seed: 5\n")
    monkeypatch.chdir(tmp_path)
    assert load_config("cfgs/x.yaml").run.seed == 5


def test_repo_root_configs_link_points_at_the_package():
    link = REPO_ROOT / "configs"
    if not (REPO_ROOT / "pyproject.toml").is_file() or not link.exists():
        pytest.skip("not a source checkout")
    assert link.resolve() == (REPO_ROOT / "gs3lam" / "configs").resolve()
    assert load_config(link / "demo.yaml") == load_config("demo")


# --- writing --------------------------------------------------------------------------------


def test_dump_load_round_trip(tmp_path):
    c = load_config(
        "replica_office0",
        ["data.resize=[320,240]", "mapping.lr_means=1e-10", "data.depth_trunc=.inf"],
    )
    path = dump_config(c, tmp_path / "out" / "config.yaml")
    assert load_config(path) == c
    text = path.read_text()
    assert "inherit_from" not in text and "resize: [320, 240]" in text
    assert math.isinf(yaml.safe_load(text)["data"]["depth_trunc"])


def test_config_from_dict_round_trip():
    c = load_config("tum_fr1_desk")
    assert config_from_dict(config_to_dict(c)) == c


# --- packaged configs -----------------------------------------------------------------------


def test_the_expected_packaged_configs_exist():
    names = set(packaged_configs())
    assert {"demo", "replica", "scannet", "tum", "7scenes", "folder"} <= names
    assert {"replica_office0", "7scenes_redkitchen"} <= names


@pytest.mark.parametrize("name", packaged_configs())
def test_every_packaged_config_loads_and_round_trips(name, tmp_path):
    c = load_config(name)
    family = name.split("_")[0]
    assert c.data.dataset == family
    assert load_config(dump_config(c, tmp_path / "c.yaml")) == c
    if name != "demo":  # the demo is cut short on purpose
        assert c.mapping.first_frame_iterations == 1000


def test_dataset_settings_follow_the_paper():
    replica, scannet = load_config("replica_office0"), load_config("scannet_scene0059_00")
    tum, kitchen = load_config("tum_fr2_xyz"), load_config("7scenes_redkitchen")
    assert (replica.tracking.iterations, replica.mapping.iterations) == (40, 60)
    assert replica.expansion.tau_unobs == 0.1
    # Replica's semantic settings depart from the paper on purpose (configs/replica.yaml says why).
    assert (replica.mapping.lr_feature, replica.mapping.weight_semantic) == (0.025, 0.2)
    assert (scannet.mapping.lr_feature, scannet.mapping.weight_semantic) == (2.5e-3, 0.01)
    assert (scannet.tracking.iterations, scannet.mapping.iterations) == (100, 30)
    for real in (scannet, tum, kitchen):
        assert real.expansion.tau_unobs == 0.5
    for tum_like in (tum, kitchen, load_config("tum_fr1_desk")):
        assert 200 <= tum_like.tracking.iterations <= 360
    for tum_like in (tum, load_config("tum_fr1_desk")):
        assert tum_like.mapping.iterations == 150
    # 7-Scenes departs from the paper on purpose (configs/7scenes.yaml gives the measurements).
    assert (kitchen.mapping.keyframe_strategy, kitchen.mapping.iterations) == ("lckm", 75)
    # Its colour is resampled into the depth camera; every other format comes registered.
    assert kitchen.data.color_intrinsics == (525, 525, 320, 240)
    assert (replica.data.color_intrinsics, tum.data.color_intrinsics) == (None, None)


# --- ablations ------------------------------------------------------------------------------


def test_ablation_switches_flip_a_default():
    assert set(ABLATIONS) == {
        "no_observed_mask",
        "no_unobserved_mask",
        "no_dsr",
        "lckm",
        "no_semantics",
    }
    base = config_to_dict(load_config("replica_office0"))
    for name, overrides in ABLATIONS.items():
        changed = config_to_dict(load_config("replica_office0", overrides))
        diff = {f"{s}.{k}" for s in base for k in base[s] if base[s][k] != changed[s][k]}
        assert diff == {ov.split("=")[0] for ov in overrides}, name

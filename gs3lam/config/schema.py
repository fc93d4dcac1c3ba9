"""The run configuration: every hyper-parameter of a gs3lam run, with the paper's values.

The schema is a tree of frozen dataclasses (:class:`Config` and one section class per
top-level YAML key). Each field carries ``metadata={"help": ..., "paper": ...}`` so that a
reference page can be generated from the schema itself (see :func:`iter_schema`).

Values are coerced and validated when a section is constructed, whichever way it is built
(YAML, overrides or Python): ints are accepted for float fields, lists for tuple fields,
everything else must have the declared type, and every problem is a :class:`ConfigError`
(a ``ValueError``) whose message starts with the full dotted key.

Ablation switches of the paper's Table "ablation" (see :data:`ABLATIONS`):

==================  ============================================
w/o M_obs           ``tracking.use_observed_mask=false``
w/o M_unobs         ``expansion.use_unobserved_mask=false``
w/o DSR             ``mapping.use_dsr=false``
LCKM (w/o RSKM)     ``mapping.keyframe_strategy=lckm``
no semantics        ``semantics.enabled=false``
==================  ============================================

"paper" references use the numbering of ``paper/gs3lam-paper.tex`` (§3 Methodology, Eq. n as
numbered there; "supp. C.1" is the supplementary's "Further Implementation Details"). Values
the paper does not state come from DESIGN §4 and say so.
"""

# No ``from __future__ import annotations`` here: field types are resolved at run time with
# typing.get_type_hints, which must also work on Python 3.9 (hence Optional, not ``X | None``).

import dataclasses
import difflib
import math
import re
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, NamedTuple, Optional

__all__ = [
    "ABLATIONS",
    "Config",
    "ConfigError",
    "DataConfig",
    "EvalConfig",
    "ExpansionConfig",
    "FieldInfo",
    "MappingConfig",
    "ModelConfig",
    "RunConfig",
    "SemanticsConfig",
    "TrackingConfig",
    "iter_schema",
]


class ConfigError(ValueError):
    """A bad configuration value; ``key`` is the full dotted key it belongs to."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key


# ---------------------------------------------------------------------------------------------
# Type coercion: one place that knows how YAML values map onto the declared field types.


def type_name(tp: Any) -> str:
    """Human-readable name of a field type, as used in error messages and docs."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is bool:
        return "a boolean (true/false)"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is typing.Union:
        inner = [a for a in args if a is not type(None)]
        return "null or " + " or ".join(type_name(a) for a in inner)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_plural(args[0])}"
        if len(set(args)) == 1:
            return f"a list of {len(args)} {_plural(args[0])}"
        return "a list [" + ", ".join(type_name(a) for a in args) + "]"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return getattr(tp, "__name__", str(tp))


def _plural(tp: Any) -> str:
    return {bool: "booleans", int: "integers", float: "numbers", str: "strings"}.get(
        tp, type_name(tp)
    )


def _describe(value: Any) -> str:
    return f"{value!r} ({type(value).__name__})"


def coerce_value(value: Any, tp: Any, key: str) -> Any:
    """Return ``value`` converted to field type ``tp``; raise ConfigError naming ``key``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)

    def fail(extra: str = "") -> ConfigError:
        return ConfigError(key, f"{key} must be {type_name(tp)}, got {_describe(value)}{extra}")

    if tp is bool:
        # Strict: 1/"yes" as a bool is more often a mistake than an intention.
        if isinstance(value, bool):
            return value
        raise fail()
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise fail()
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):
            # PyYAML follows YAML 1.1, where 1e-4 (no dot) is a string, not a float.
            try:
                return float(value)
            except ValueError:
                pass
        raise fail()
    if tp is str:
        if isinstance(value, str):
            return value
        raise fail(" (quote it in YAML)" if isinstance(value, (int, float)) else "")
    if origin is Literal:
        if isinstance(value, str) and value in args:
            return value
        close = difflib.get_close_matches(str(value), [str(a) for a in args], n=1, cutoff=0.5)
        raise fail(f"; did you mean {close[0]!r}?" if close else "")
    if origin is typing.Union:
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"unsupported config field type {tp} at {key}")
        try:
            return coerce_value(value, inner[0], key)
        except ConfigError:
            raise fail() from None
    if origin is tuple and isinstance(value, Mapping) and _is_pairs(args):
        value = list(value.items())  # {raw: id} written as a YAML mapping
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise fail()
        if len(args) == 2 and args[1] is Ellipsis:
            item_types = (args[0],) * len(value)
        elif len(value) != len(args):
            raise fail()
        else:
            item_types = args
        return tuple(
            coerce_value(v, t, f"{key}[{i}]") for i, (v, t) in enumerate(zip(value, item_types))
        )
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        raise fail()
    raise TypeError(f"unsupported config field type {tp} at {key}")


def _is_pairs(args: tuple) -> bool:
    """Whether a tuple type is a list of 2-tuples (which a YAML mapping may spell)."""
    return len(args) == 2 and args[1] is Ellipsis and len(typing.get_args(args[0])) == 2


# ---------------------------------------------------------------------------------------------
# Section base class and field helpers.


def _field(default: Any, help: str, paper: str = "") -> Any:
    return field(default=default, metadata={"help": help, "paper": paper})


def _section(cls: type, help: str) -> Any:
    return field(default_factory=cls, metadata={"help": help, "paper": ""})


class _Section:
    """Coerces every field to its declared type, then runs the section's own checks."""

    _path: ClassVar[str] = ""  # dotted key of this section in the tree ("" for the root)

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = coerce_value(getattr(self, f.name), hints[f.name], self._key(f.name))
            object.__setattr__(self, f.name, value)  # frozen: the sanctioned way in __post_init__
        self._validate()

    def _validate(self) -> None:
        """Range and consistency checks; overridden per section."""

    def _key(self, name: str) -> str:
        return f"{self._path}.{name}" if self._path else name

    def _require(self, name: str, ok: bool, expectation: str) -> None:
        # Written as "not ok" so that NaN fails every range check.
        if not ok:
            key = self._key(name)
            raise ConfigError(key, f"{key} must be {expectation}, got {getattr(self, name)!r}")

    def _at_least(self, name: str, low: float) -> None:
        value = getattr(self, name)
        self._require(name, value >= low, f">= {low}")

    def _positive(self, name: str) -> None:
        value = getattr(self, name)
        self._require(name, value > 0, "> 0")

    def _unit(self, name: str) -> None:
        value = getattr(self, name)
        self._require(name, 0.0 <= value <= 1.0, "in [0, 1]")


# ---------------------------------------------------------------------------------------------
# Sections.

Dataset = Literal["demo", "replica", "scannet", "tum", "7scenes", "folder"]


@dataclass(frozen=True)
class DataConfig(_Section):
    """Which RGB-D sequence to read and how. Whether labels are used is ``semantics.enabled``."""

    _path: ClassVar[str] = "data"

    dataset: Dataset = _field(
        "demo",
        "Sequence format: 'demo' is the embedded synthetic scene (no files needed); 'folder' is "
        "a generic folder with camera.yaml, rgb/ and depth/.",
        "DESIGN §5",
    )
    root: str = _field(
        "",
        "Folder of the sequence; relative paths are taken from the working directory. Unused "
        "by 'demo'.",
        "DESIGN §5",
    )
    first_frame: int = _field(0, "Index of the first frame used.")
    last_frame: int = _field(-1, "Index of the last frame used (inclusive); -1 = to the end.")
    stride: int = _field(1, "Use every stride-th frame between first_frame and last_frame.")
    depth_scale: Optional[float] = _field(
        None,
        "Raw depth units per metre (metres = raw / depth_scale); null = the format's own "
        "(Replica 6553.5, TUM 5000, ScanNet and 7-Scenes 1000, folder: its camera.yaml).",
        "DESIGN §5",
    )
    depth_trunc: Optional[float] = _field(
        None, "Depths beyond this many metres are treated as invalid; null = keep all."
    )
    resize: Optional[tuple[int, int]] = _field(
        None,
        "[width, height] to resize the frames to (intrinsics scaled to match); null = native.",
    )
    color_intrinsics: Optional[tuple[float, float, float, float]] = _field(
        None,
        "[fx, fy, cx, cy] of the colour camera at the native resolution, for data whose colour "
        "is not registered to depth (7-Scenes): colour is resampled into the depth camera, "
        "taken to share its optical centre (no baseline); null = already registered.",
        "DESIGN §5",
    )
    crop: int = _field(
        0,
        "Pixels cut from every side of the native frames before any resize (invalid borders, "
        "e.g. ScanNet's black undistortion rim); cx and cy move with the crop.",
        "DESIGN §5",
    )
    camera: Optional[str] = _field(
        None,
        "tum and folder formats: camera.yaml (fx fy cx cy width height depth_scale, optional "
        "distortion) overriding the intrinsics; null = <root>/camera.yaml if there is one, else "
        "(tum) the freiburg1/2/3 calibration named by the folder.",
        "DESIGN §5",
    )
    time_tolerance: float = _field(
        0.02,
        "Seconds: TUM and folder frames are associated (colour-depth, frame-pose) with the "
        "nearest timestamp no farther than this (TUM's associate.py uses 0.02).",
        "DESIGN §5",
    )
    pose_lookup: Literal["interpolate", "nearest"] = _field(
        "interpolate",
        "Ground-truth pose of a timestamped frame: 'interpolate' (linear translation, slerp "
        "between the bracketing poses) or 'nearest'; a frame with no pose within "
        "time_tolerance has none.",
    )
    pairing: Literal["auto", "name", "timestamp"] = _field(
        "auto",
        "Folder format: pair rgb/ and depth/ files by equal file stem ('name'), or by the "
        "nearest timestamp read from numeric stems ('timestamp'); 'auto' = name when every "
        "stem has a partner, else timestamp.",
    )
    label_map: Optional[str] = _field(
        None,
        "YAML/JSON label map (classes with names and colours, ignore_index, optional remap of "
        "raw ids) overriding the dataset's own classes.",
        "DESIGN §5",
    )
    label_remap: Optional[tuple[tuple[int, int], ...]] = _field(
        None,
        "Raw label id -> class id, as a mapping {raw: id} or pairs [[raw, id], ...]; raw ids "
        "not listed become the ignore index.",
    )
    label_dir: Optional[str] = _field(
        None,
        "Folder of pseudo-labels <frame stem>.png (single-channel class ids) used instead of the "
        "dataset's labels, e.g. from a 2D segmenter.",
    )
    skip_bad_frames: bool = _field(
        False,
        "Skip a frame whose files cannot be read or fail the checks (wrong size or dtype, "
        "non-rigid pose) with a warning; false = stop with an error naming the file.",
    )

    def _validate(self) -> None:
        self._at_least("first_frame", 0)
        last, first = self.last_frame, self.first_frame
        self._require("last_frame", last == -1 or last >= first, f"-1 or >= first_frame ({first})")
        self._at_least("stride", 1)
        if self.depth_scale is not None:
            self._positive("depth_scale")
        if self.depth_trunc is not None:
            self._positive("depth_trunc")
        if self.resize is not None:
            self._require("resize", min(self.resize) > 0, "[width, height] with both > 0")
        self._at_least("crop", 0)
        if self.color_intrinsics is not None:
            fx, fy = self.color_intrinsics[:2]
            ok = all(math.isfinite(v) for v in self.color_intrinsics) and fx > 0 and fy > 0
            self._require("color_intrinsics", ok, "[fx, fy, cx, cy], finite, fx and fy > 0")
        self._positive("time_tolerance")
        if self.label_remap is not None:
            ids = [raw for raw, _ in self.label_remap]
            ok = len(set(ids)) == len(ids) and min(min(p) for p in self.label_remap) >= 0
            self._require("label_remap", ok or not ids, "pairs of ids >= 0, each raw id once")


@dataclass(frozen=True)
class ModelConfig(_Section):
    """The SG-Field's parameterisation and how new Gaussians are initialised."""

    _path: ClassVar[str] = "model"

    isotropic: bool = _field(
        True,
        "One scale per Gaussian (spheres); false = three scales and a free rotation.",
        "§3.2 Eq. 2; isotropic default: DESIGN §4",
    )
    n_features: int = _field(
        16,
        "N_sem: semantic feature channels per Gaussian, decoded to K classes by a 1x1 conv.",
        "§3.2 Eq. 1, 7, 8; value: DESIGN §4",
    )
    init_opacity_logit: float = _field(
        0.0, "Opacity logit of new Gaussians (0 = opacity 0.5).", "§3.3 (DSR): opacity 0.5"
    )
    init_scale_factor: float = _field(
        1.0,
        "New Gaussians get scale factor * d / f, f = (fx + fy) / 2, d the pixel's depth.",
        "§3.3 (DSR): scale d / f",
    )
    # sqrt(pi) = 0.5 / C0 with C0 the degree-0 SH constant: the authors draw (u - 0.5) / C0.
    feature_init_range: tuple[float, float] = _field(
        (-math.sqrt(math.pi), math.sqrt(math.pi)),
        "[low, high] of the uniform distribution of new Gaussians' semantic features.",
        "§3.3 (DSR): random features; range: DESIGN §4",
    )

    max_gaussians: int = _field(
        0,
        "Cap on the map's size: expansion (and frame 0) add no Gaussians beyond it and say so "
        "in the log; 0 = no cap.",
        "ours (reliability)",
    )

    def _validate(self) -> None:
        self._at_least("n_features", 0)
        self._at_least("max_gaussians", 0)
        self._require("init_opacity_logit", math.isfinite(self.init_opacity_logit), "finite")
        self._positive("init_scale_factor")
        low, high = self.feature_init_range
        ok = math.isfinite(low) and math.isfinite(high) and low <= high
        self._require("feature_init_range", ok, "finite [low, high] with low <= high")


@dataclass(frozen=True)
class SemanticsConfig(_Section):
    """Semantic features, decoder and semantic losses."""

    _path: ClassVar[str] = "semantics"

    enabled: bool = _field(
        True,
        "Learn semantic features and the decoder from the dataset's labels; false = the "
        "'no semantics' ablation (no semantic loss in tracking or mapping, no decoder).",
        "§3.2; ablation switch",
    )
    num_classes: Optional[int] = _field(
        None, "K, the decoder's output classes; null = from the dataset's label map.", "§3.2 Eq. 8"
    )
    normalize_ce: bool = _field(
        True,
        "Divide the cross-entropy by ln K so that its weight does not depend on K.",
        "§3.3 Eq. 16 (the paper writes BCE; CE / ln K: DESIGN §4)",
    )

    def _validate(self) -> None:
        if self.num_classes is not None:
            self._at_least("num_classes", 2)


@dataclass(frozen=True)
class TrackingConfig(_Section):
    """Frame-to-model pose optimisation with the map frozen."""

    _path: ClassVar[str] = "tracking"

    iterations: int = _field(
        40,
        "Optimisation steps per frame (Replica 40, ScanNet 100, TUM-like real data 200-360).",
        "supp. C.1; TUM-like: DESIGN §4",
    )
    lr_rotation: float = _field(4e-4, "Adam learning rate of the pose quaternion.", "supp. C.1")
    lr_translation: float = _field(2e-3, "Adam learning rate of the translation.", "supp. C.1")
    weight_color: float = _field(
        0.5, "lambda_c^t: weight of the colour L1.", "§3.4 Eq. 21; supp. C.1"
    )
    weight_depth: float = _field(
        1.0, "lambda_d^t: weight of the depth L1.", "§3.4 Eq. 21; supp. C.1"
    )
    weight_semantic: float = _field(
        0.001, "lambda_s^t: weight of the semantic loss.", "§3.4 Eq. 21; supp. C.1"
    )
    use_observed_mask: bool = _field(
        True,
        "Restrict the loss to M_obs; false = the 'w/o M_obs' ablation (all valid-depth pixels).",
        "§3.4 Eq. 21; Table 'ablation'",
    )
    tau_obs: float = _field(
        0.99,
        "tau_obs: rendered alpha above which a pixel counts as observed (M_obs).",
        "§3.4 Eq. 21; value: DESIGN §4",
    )
    depth_outlier_factor: float = _field(
        10.0,
        "M_obs drops pixels whose depth error is >= this factor times the median error.",
        "§3.4 Eq. 21",
    )
    constant_velocity: bool = _field(
        True,
        "Start from T_{t-1} T_{t-2}^-1 T_{t-1}; false = start from T_{t-1}.",
        "§3.4 Eq. 19",
    )
    keep_best_pose: bool = _field(
        True, "Keep the pose of the step with the lowest loss instead of the last.", "DESIGN §4"
    )
    stop_tolerance: float = _field(
        0.0,
        "Stop a frame's tracking early once the best loss fell by less than this fraction over "
        "the last stop_window iterations; 0 = always run all iterations (the paper).",
        "ours (speed)",
    )
    stop_window: int = _field(
        20, "Iterations between the early-stop checks (one host read each).", "ours (speed)"
    )
    use_gt_poses: bool = _field(
        False,
        "Take every frame's pose from the dataset (relative to frame 0, which stays at the "
        "identity) instead of tracking it: mapping only, e.g. to judge the map apart from "
        "the tracking, or to map with poses from another system. Every frame needs a pose.",
        "ours (diagnosis)",
    )

    lost_loss_ratio: float = _field(
        3.0,
        "The track is lost when a frame's best tracking loss exceeds this factor times the "
        "median of the last lost_history good frames'; it is then tracked again from the last "
        "good pose, and if still lost the frame is not mapped (after lost_history lost frames "
        "in a row it is mapped anyway). 0 = never lost.",
        "ours (reliability)",
    )
    lost_history: int = _field(
        5,
        "Good frames whose tracking losses give the reference of lost_loss_ratio; also the "
        "number of lost frames in a row after which frames are mapped again.",
        "ours (reliability)",
    )

    def _validate(self) -> None:
        self._at_least("iterations", 0)
        for f in dataclasses.fields(self):
            if f.name.startswith(("lr_", "weight_")):
                self._at_least(f.name, 0)
        self._unit("tau_obs")
        self._positive("depth_outlier_factor")
        ratio = self.lost_loss_ratio
        self._require("lost_loss_ratio", ratio == 0 or ratio > 1, "0 (off) or > 1")
        self._at_least("lost_history", 1)
        self._require("stop_tolerance", 0.0 <= self.stop_tolerance < 1.0, "in [0, 1)")
        self._at_least("stop_window", 1)


@dataclass(frozen=True)
class ExpansionConfig(_Section):
    """Adaptive 3D Gaussian expansion after each tracked frame."""

    _path: ClassVar[str] = "expansion"

    enabled: bool = _field(
        True, "Add Gaussians after tracking; false = the map never grows after frame 0."
    )
    use_unobserved_mask: bool = _field(
        True,
        "Add Gaussians only at valid-depth pixels of M_unobs; false = the 'w/o M_unobs' ablation "
        "(a random sample of valid-depth pixels, see random_fraction).",
        "§3.3 Eq. 11; §4 ablation",
    )
    tau_unobs: float = _field(
        0.1,
        "tau_unobs: rendered alpha below which a pixel is unobserved (Replica 0.1, else 0.5).",
        "§3.3 Eq. 11; values: DESIGN §4",
    )
    depth_error_factor: float = _field(
        50.0,
        "M_unobs also takes pixels rendered behind the measurement by more than this factor "
        "times the median depth error.",
        "§3.3 Eq. 11",
    )
    random_fraction: float = _field(
        0.05,
        "Share of valid-depth pixels that get a Gaussian when use_unobserved_mask is false "
        "(the paper gives no number).",
        "§4 ablation; value: ours",
    )

    def _validate(self) -> None:
        self._unit("tau_unobs")
        self._positive("depth_error_factor")
        self._require("random_fraction", 0.0 < self.random_fraction <= 1.0, "in (0, 1]")


KeyframeStrategy = Literal["rskm", "lckm"]


@dataclass(frozen=True)
class MappingConfig(_Section):
    """Optimisation of the SG-Field and decoder on the current frame and keyframes."""

    _path: ClassVar[str] = "mapping"

    iterations: int = _field(
        60,
        "Optimisation steps per frame (Replica 60, ScanNet 30, TUM-like real data 150).",
        "supp. C.1; TUM-like: DESIGN §4",
    )
    first_frame_iterations: int = _field(
        1000, "k_init: optimisation steps on frame 0.", "§3.4; value: DESIGN §4"
    )
    lr_means: float = _field(1e-4, "Adam learning rate of the Gaussian centres.", "supp. C.1")
    lr_color: float = _field(2.5e-3, "Adam learning rate of the RGB colours.", "supp. C.1")
    lr_rotation: float = _field(1e-3, "Adam learning rate of the quaternions.", "supp. C.1")
    lr_opacity: float = _field(0.05, "Adam learning rate of the opacity logits.", "supp. C.1")
    lr_scale: float = _field(1e-3, "Adam learning rate of the log-scales.", "supp. C.1")
    lr_feature: float = _field(2.5e-3, "Adam learning rate of the semantic features.", "supp. C.1")
    lr_decoder: float = _field(
        5e-4, "Adam learning rate of the 1x1 conv decoder.", "DESIGN §4 (not in the paper)"
    )
    weight_color: float = _field(
        0.5, "lambda_c^m: weight of the colour loss.", "§3.3 Eq. 18; supp. C.1"
    )
    weight_depth: float = _field(
        1.0, "lambda_d^m: weight of the depth L1.", "§3.3 Eq. 18; supp. C.1"
    )
    weight_semantic: float = _field(
        0.01, "lambda_s^m: weight of the semantic loss.", "§3.3 Eq. 18; supp. C.1"
    )
    ssim_weight: float = _field(
        0.2, "lambda in (1 - lambda) L1 + lambda (1 - SSIM) of the colour loss.", "§3.3 Eq. 15"
    )
    ssim_window: int = _field(11, "Side of the SSIM Gaussian window (odd).", "DESIGN §4")
    ssim_sigma: float = _field(1.5, "Standard deviation of the SSIM window, in pixels.")
    use_dsr: bool = _field(
        True,
        "Depth-adaptive scale regularisation; false = the 'w/o DSR' ablation.",
        "§3.3 Eq. 12; Table 'ablation'",
    )
    dsr_weight_big: float = _field(
        0.01,
        "lambda_big^m: weight of L_big (mean of scales above mu + k sigma).",
        "§3.3 Eq. 12, 18; supp. C.1",
    )
    dsr_weight_small: float = _field(
        0.001,
        "lambda_small^m: weight of L_small (mean of -log scale below mu - k sigma).",
        "§3.3 Eq. 12, 18; supp. C.1",
    )
    dsr_sigma_band: float = _field(
        2.0, "k of the mu +- k sigma band of DSR, over all Gaussians' scales.", "§3.3 Eq. 12"
    )
    keyframe_strategy: KeyframeStrategy = _field(
        "rskm",
        "'rskm': random sampling over all keyframes; 'lckm': SplaTAM-style covisible window "
        "(the 'w/o RSKM' ablation).",
        "§3.3 Eq. 13; Table 'ablation'",
    )
    keyframe_every: int = _field(
        5, "Frame 0 and every keyframe_every-th frame become keyframes.", "DESIGN §4"
    )
    t_opt: int = _field(
        5,
        "RSKM: step i uses the current frame when i mod t_opt = 0, else a random keyframe.",
        "§3.3 Eq. 13; value: DESIGN §4",
    )
    lckm_window: int = _field(
        24,
        "LCKM: frames optimised together (current, last keyframe and the most overlapping "
        "keyframes); the authors' configs use 24 Replica, 10 ScanNet, 20 TUM.",
        "§3.3 (LCKM baseline)",
    )
    lckm_sample_pixels: int = _field(
        1600, "LCKM: current-frame pixels back-projected to measure keyframe overlap."
    )
    use_pruning: bool = _field(True, "Prune Gaussians at the prune_iterations steps.", "DESIGN §4")
    prune_iterations: tuple[int, ...] = _field(
        (0, 20), "Mapping steps (of each frame) at which to prune.", "DESIGN §4"
    )
    prune_min_opacity: float = _field(
        0.005, "Remove Gaussians with opacity below this.", "DESIGN §4"
    )
    prune_max_scale_ratio: float = _field(
        0.1, "Remove Gaussians with scale above this fraction of the scene radius.", "DESIGN §4"
    )
    prune_min_scale_ratio: float = _field(
        0.001, "Remove Gaussians with scale below this fraction of the scene radius.", "DESIGN §4"
    )
    scene_radius_depth_ratio: float = _field(
        3.0,
        "Scene radius = largest valid depth of frame 0 / this ratio (the authors' configs: 3 "
        "Replica and ScanNet, 2 TUM).",
        "DESIGN §4",
    )

    def _validate(self) -> None:
        self._at_least("iterations", 0)
        self._at_least("first_frame_iterations", 0)
        for f in dataclasses.fields(self):
            if f.name.startswith(("lr_", "weight_", "dsr_weight_")):
                self._at_least(f.name, 0)
        self._unit("ssim_weight")
        self._require(
            "ssim_window", self.ssim_window >= 1 and self.ssim_window % 2 == 1, "odd and >= 1"
        )
        self._positive("ssim_sigma")
        self._positive("dsr_sigma_band")
        self._at_least("keyframe_every", 1)
        self._at_least("t_opt", 1)
        self._at_least("lckm_window", 1)
        self._at_least("lckm_sample_pixels", 1)
        self._require(
            "prune_iterations", all(i >= 0 for i in self.prune_iterations), "a list of steps >= 0"
        )
        self._unit("prune_min_opacity")
        self._positive("prune_max_scale_ratio")
        self._at_least("prune_min_scale_ratio", 0)
        self._require(
            "prune_max_scale_ratio",
            self.prune_max_scale_ratio > self.prune_min_scale_ratio,
            f"> {self._key('prune_min_scale_ratio')} ({self.prune_min_scale_ratio})",
        )
        self._positive("scene_radius_depth_ratio")


LogLevel = Literal["debug", "info", "warning", "error"]
_DEVICE = re.compile(r"auto|cpu|cuda(:\d+)?")


@dataclass(frozen=True)
class RunConfig(_Section):
    """Where and how the run executes (``--device``, ``--output`` and ``--seed`` set these)."""

    _path: ClassVar[str] = "run"

    device: str = _field(
        "auto", "'auto' (CUDA when available, else CPU), 'cpu', 'cuda' or 'cuda:N'.", "DESIGN §5"
    )
    seed: int = _field(0, "Seed of every random generator (torch, numpy, Python).")
    deterministic: bool = _field(
        False,
        "Ask torch for deterministic algorithms. The CPU rasterizer is deterministic anyway; "
        "the CUDA backward sums with atomics and stays run-to-run noisy at float precision.",
    )
    output_dir: str = _field("outputs", "Folder the run writes its results into.", "DESIGN §5")
    checkpoint_every: int = _field(
        100, "Write checkpoint/ every this many frames (and at the end); 0 = only at the end."
    )
    progress: bool = _field(True, "Show a progress bar (the CLI only).")
    log_level: LogLevel = _field("info", "Level of gs3lam's log messages.")
    sync_free_renders: Literal["auto", "always", "never"] = _field(
        "auto",
        "Give the SLAM loops' renders an intersection capacity (rasterize's "
        "max_intersections: the view's last count x intersection_margin), so that on CUDA "
        "they do not wait for the GPU and the host queues the next work meanwhile. 'auto': "
        "on CUDA only (the CPU gains nothing). A render that needs more is redone (tracking) "
        "or its step skipped (mapping), and counted in metrics.json.",
    )
    intersection_margin: float = _field(
        1.5, "Capacity of a sync-free render over the count its view had last time (>= 1)."
    )
    cuda_graphs: bool = _field(
        True,
        "Replay each frame's tracking iterations, after an eager one, as one CUDA graph "
        "(one launch per iteration instead of a few hundred), and mapping's after its first "
        "(synced) step, each view copied into fixed buffers first (a pruning sets Gaussians "
        "aside until the frame ends). "
        "Only with sync-free renders, so the CPU runs eagerly whatever this says; a capture "
        "that fails falls back to eager with a warning. On Replica it halved tracking's time "
        "per iteration on an H100 (README).",
    )

    def _validate(self) -> None:
        self._at_least("intersection_margin", 1.0)
        self._require(
            "device",
            _DEVICE.fullmatch(self.device) is not None,
            "'auto', 'cpu', 'cuda' or 'cuda:N'",
        )
        self._require("seed", 0 <= self.seed < 2**32, "in [0, 2**32)")
        self._require("output_dir", self.output_dir != "", "a non-empty path")
        self._at_least("checkpoint_every", 0)


@dataclass(frozen=True)
class EvalConfig(_Section):
    """Metrics computed at the end of a run."""

    _path: ClassVar[str] = "eval"

    enabled: bool = _field(True, "Compute metrics.json at the end of the run (gs3lam-eval).")
    every: int = _field(
        5, "Evaluate rendering metrics on every every-th frame (the authors' protocol: 5)."
    )
    plots: bool = _field(True, "Write PNG plots into plots/ (needs matplotlib: the plots extra).")

    def _validate(self) -> None:
        self._at_least("every", 1)


@dataclass(frozen=True)
class Config(_Section):
    """A complete, validated gs3lam run configuration."""

    data: DataConfig = _section(DataConfig, "Input sequence.")
    model: ModelConfig = _section(ModelConfig, "SG-Field parameterisation and initialisation.")
    semantics: SemanticsConfig = _section(SemanticsConfig, "Semantic features and losses.")
    tracking: TrackingConfig = _section(TrackingConfig, "Frame-to-model tracking.")
    expansion: ExpansionConfig = _section(ExpansionConfig, "Adaptive Gaussian expansion.")
    mapping: MappingConfig = _section(MappingConfig, "SG-Field optimisation and keyframes.")
    run: RunConfig = _section(RunConfig, "Device, seed, outputs.")
    eval: EvalConfig = _section(EvalConfig, "Metrics and plots.")

    def _validate(self) -> None:
        if self.semantics.enabled and self.model.n_features < 1:
            raise ConfigError(
                "model.n_features",
                f"model.n_features must be >= 1 when semantics.enabled is true, "
                f"got {self.model.n_features}",
            )


#: Ablation switches of the paper's Table "ablation" as overrides (read-only).
ABLATIONS: Mapping[str, tuple[str, ...]] = types.MappingProxyType(
    {
        "no_observed_mask": ("tracking.use_observed_mask=false",),
        "no_unobserved_mask": ("expansion.use_unobserved_mask=false",),
        "no_dsr": ("mapping.use_dsr=false",),
        "lckm": ("mapping.keyframe_strategy=lckm",),
        "no_semantics": ("semantics.enabled=false",),
    }
)


# ---------------------------------------------------------------------------------------------
# Schema introspection (docs, key suggestions).


class FieldInfo(NamedTuple):
    key: str  # full dotted key, e.g. "tracking.iterations"
    type: Any  # the declared type (a section class for sections)
    default: Any
    help: str
    paper: str
    is_section: bool


def is_section_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp) and issubclass(tp, _Section)


def iter_schema(cls: type = Config, prefix: str = "") -> Iterator[FieldInfo]:
    """Every field of the schema, depth first, sections before their fields."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        tp = hints[f.name]
        section = is_section_type(tp)
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        yield FieldInfo(
            key, tp, default, f.metadata.get("help", ""), f.metadata.get("paper", ""), section
        )
        if section:
            yield from iter_schema(tp, key + ".")

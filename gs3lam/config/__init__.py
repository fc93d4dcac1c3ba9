"""Run configuration: a schema of frozen dataclasses, loaded from YAML with overrides.

>>> from gs3lam.config import load_config
>>> cfg = load_config("demo", ["tracking.iterations=5"])  # doctest: +SKIP
>>> cfg.tracking.iterations  # doctest: +SKIP
5
"""

from gs3lam.config.loader import (
    INHERIT_KEY,
    PACKAGED_CONFIG_DIR,
    config_from_dict,
    config_to_dict,
    config_to_yaml,
    dump_config,
    load_config,
    packaged_configs,
    parse_override,
    resolve_config_path,
)
from gs3lam.config.schema import (
    ABLATIONS,
    Config,
    ConfigError,
    DataConfig,
    EvalConfig,
    ExpansionConfig,
    FieldInfo,
    MappingConfig,
    ModelConfig,
    RunConfig,
    SemanticsConfig,
    TrackingConfig,
    iter_schema,
)

__all__ = [
    "ABLATIONS",
    "INHERIT_KEY",
    "PACKAGED_CONFIG_DIR",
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
    "config_from_dict",
    "config_to_dict",
    "config_to_yaml",
    "dump_config",
    "iter_schema",
    "load_config",
    "packaged_configs",
    "parse_override",
    "resolve_config_path",
]

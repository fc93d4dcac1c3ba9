"""Build a :class:`~gs3lam.config.schema.Config` from YAML files and ``key.sub=value`` overrides.

Resolution rules:

- ``load_config(source)``: a ``source`` without a path separator and without a ``.yaml``/
  ``.yml`` suffix is a *bare name* of a config shipped in the package (``"demo"`` ->
  ``gs3lam/configs/demo.yaml``), so it works outside a checkout; anything else is a path
  (relative to the working directory).
- ``inherit_from: <ref>`` (top level of a file) loads ``<ref>`` first and deep-merges the file
  over it. A path ref is relative to the including file; a bare name is looked up next to the
  including file first, then among the packaged configs. Chains may be of any length; a cycle
  is an error.
- Overrides are applied in order after the file chain; their values follow YAML scalar rules
  (``40``, ``lckm``, ``[320,240]``, ``null``, ``true``). For string fields an unquoted value
  that YAML reads as something else (``data.root=2024``) is taken verbatim.
- Every key is checked against the schema: an unknown key is a ``ValueError`` naming where it
  came from and the closest valid keys. Values are then coerced and validated by the schema.
"""

from __future__ import annotations

import dataclasses
import difflib
import logging
import re
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from gs3lam._version import __version__
from gs3lam.config.schema import Config, ConfigError, is_section_type, iter_schema

__all__ = [
    "INHERIT_KEY",
    "PACKAGED_CONFIG_DIR",
    "config_from_dict",
    "config_to_dict",
    "config_to_yaml",
    "dump_config",
    "load_config",
    "packaged_configs",
    "parse_override",
    "resolve_config_path",
]

logger = logging.getLogger(__name__)

#: Folder of the configs shipped inside the package (``gs3lam/configs``).
PACKAGED_CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
INHERIT_KEY = "inherit_from"
_SUFFIXES = (".yaml", ".yml")


# ---------------------------------------------------------------------------------------------
# Finding files.


def packaged_configs() -> list[str]:
    """Bare names of the configs shipped with the package, sorted."""
    return sorted(p.stem for p in PACKAGED_CONFIG_DIR.glob("*.yaml"))


def _is_bare_name(ref: str) -> bool:
    return (
        ref not in ("", ".", "..")
        and "/" not in ref
        and "\\" not in ref
        and not ref.lower().endswith(_SUFFIXES)
    )


def resolve_config_path(source: str | Path, relative_to: Path | None = None) -> Path:
    """The file that ``source`` (a path or a bare name) refers to.

    ``relative_to`` is the folder of the including file for ``inherit_from`` refs; ``None``
    for a top-level source (paths are then relative to the working directory).
    """
    if isinstance(source, str) and _is_bare_name(source):
        if relative_to is not None and (relative_to / f"{source}.yaml").is_file():
            return relative_to / f"{source}.yaml"
        packaged = PACKAGED_CONFIG_DIR / f"{source}.yaml"
        if packaged.is_file():
            return packaged
        names = packaged_configs()
        close = difflib.get_close_matches(source, names, n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise FileNotFoundError(
            f"no config named {source!r}{hint} (packaged: {', '.join(names)}); "
            "to load a file give its path, ending in .yaml"
        )
    path = Path(source).expanduser()
    if relative_to is not None and not path.is_absolute():
        path = relative_to / path
    if not path.is_file():
        what = "is a folder, not a config file" if path.is_dir() else "not found"
        hint = ""
        if Path(source).parent == Path(".") and (PACKAGED_CONFIG_DIR / Path(source).name).is_file():
            hint = f" (the packaged config of that name is --config {Path(source).stem})"
        raise FileNotFoundError(f"config file {what}: {path}{hint}")
    return path


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise FileNotFoundError(f"cannot read config file {path}: {e.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}") from None
    if data is None:  # an empty file (or only comments) sets nothing
        return {}
    if not isinstance(data, dict):
        raise ValueError(
            f"{path}: a config file must be a mapping of keys, got {type(data).__name__}"
        )
    return data


# ---------------------------------------------------------------------------------------------
# Checking keys against the schema.


def _schema_types() -> dict[str, Any]:
    return {info.key: info.type for info in iter_schema()}


def _shares_word_start(name: str, key_leaf: str) -> bool:
    """Whether ``name`` and one of the ``_``-separated words of ``key_leaf`` begin alike."""
    if len(name) < 3:
        return False
    need = min(4, len(name))
    return any(len(w) >= need and w[:need] == name[:need] for w in key_leaf.split("_"))


def _closest_keys(key: str, also: str = "", n: int = 3) -> list[str]:
    """Valid dotted keys closest to the unknown ``key`` (whose parent is valid).

    Keys are compared by their last part; keys of other sections count slightly less, so
    that a key put in the wrong section (``tracking.tau_unobs``) still finds its home.
    ``also`` is a second spelling of the last part to try (``lr.means`` -> ``lr_means``).
    """
    parent, _, leaf = key.rpartition(".")
    scored = []
    for info in iter_schema():
        k_parent, _, k_leaf = info.key.rpartition(".")
        if info.is_section and parent:  # a section is no stand-in for a value
            continue
        ratio = 0.0
        for x in {leaf, also or leaf}:
            ratio = max(ratio, difflib.SequenceMatcher(None, x, k_leaf).ratio())
            if _shares_word_start(x, k_leaf):  # "prune" -> "use_pruning", "prune_iterations"
                ratio = max(ratio, 0.85)
        scored.append((ratio * (1.0 if k_parent == parent else 0.9), info.key))
    scored.sort(key=lambda s: -s[0])
    # Only the near-best: a clear match should not be diluted by weak ones.
    cutoff = max(0.6, scored[0][0] - 0.1)
    return [k for score, k in scored[:n] if score >= cutoff]


def _unknown_key_error(key: str, value: Any, source: str) -> ConfigError:
    # "a: {b: {c: 1}}" under an unknown "a" may be a flattened key written nested (a_b_c).
    rest, sub = [key.rpartition(".")[2]], value
    while isinstance(sub, Mapping) and len(sub) == 1:
        ((k, sub),) = sub.items()
        rest.append(str(k))
    close = _closest_keys(key, "_".join(rest))
    if close:
        hint = "did you mean " + ", ".join(close) + "?"
    else:
        parent = key.rpartition(".")[0]
        siblings = [k for k in _schema_types() if k.rpartition(".")[0] == parent]
        hint = "valid keys here: " + ", ".join(siblings)
    return ConfigError(key, f"unknown config key {key!r} in {source}; {hint}")


def _check_keys(data: Mapping[Any, Any], cls: type, prefix: str, source: str) -> None:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k, value in data.items():
        if not isinstance(k, str):
            raise ConfigError(prefix + str(k), f"{source}: config keys must be strings, got {k!r}")
        key = prefix + k
        if k == INHERIT_KEY and prefix == "":
            raise ConfigError(key, f"{source}: inherit_from is only allowed at the top of a file")
        if k not in names:
            raise _unknown_key_error(key, value, source)
        tp = hints[k]
        if is_section_type(tp) and value is not None:  # "section:" with nothing under it is {}
            if not isinstance(value, Mapping):
                raise ConfigError(
                    key, f"{source}: {key} must be a mapping of its keys, got {value!r}"
                )
            _check_keys(value, tp, key + ".", source)


def _merge(
    base: dict[str, Any],
    update: Mapping[str, Any],
    cls: type,
    prefix: str,
    origins: dict[str, str],
    source: str,
) -> dict[str, Any]:
    """``update`` over ``base``, recursively for sections; lists and scalars are replaced."""
    hints = typing.get_type_hints(cls)
    out = dict(base)
    for k, value in update.items():
        tp = hints[k]
        if is_section_type(tp):
            out[k] = _merge(
                dict(out.get(k) or {}), value or {}, tp, f"{prefix}{k}.", origins, source
            )
        else:
            out[k] = value
            origins[prefix + k] = source
    return out


# ---------------------------------------------------------------------------------------------
# Files with inherit_from, overrides.


def _load_file(path: Path, chain: tuple[Path, ...], origins: dict[str, str]) -> dict[str, Any]:
    real = path.resolve()
    if real in chain:
        loop = (*chain[chain.index(real) :], real)
        raise ValueError("inherit_from cycle: " + " -> ".join(str(p) for p in loop))
    data = _read_yaml(path)
    ref = data.pop(INHERIT_KEY, None)
    source = str(path)
    _check_keys(data, Config, "", source)
    base: dict[str, Any] = {}
    if ref is not None:
        if not isinstance(ref, str) or not ref.strip():
            raise ValueError(
                f"{source}: inherit_from must be a file path or a config name, got {ref!r}"
            )
        try:
            parent = resolve_config_path(ref.strip(), relative_to=path.parent)
        except FileNotFoundError as e:
            raise FileNotFoundError(f"{source}: inherit_from {ref!r}: {e}") from None
        base = _load_file(parent, (*chain, real), origins)
    return _merge(base, data, Config, "", origins, source)


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``"key.sub=value"`` into the dotted key and the value parsed as YAML."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or "" in key.split("."):
        raise ValueError(
            f"override {text!r} is not of the form key.sub=value (e.g. tracking.iterations=40)"
        )
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as e:
        raise ValueError(f"override {text!r}: the value is not valid YAML: {e}") from None
    return key, value


def _is_str_type(tp: Any) -> bool:
    return tp is str or (typing.get_origin(tp) is typing.Union and str in typing.get_args(tp))


def _apply_override(tree: dict[str, Any], text: str, origins: dict[str, str]) -> dict[str, Any]:
    key, value = parse_override(text)
    source = f"override {text!r}"
    if key == INHERIT_KEY:
        raise ValueError(
            f"{source}: inherit_from cannot be overridden; pass that file as the config"
        )
    nested: Any = value
    for part in reversed(key.split(".")):
        nested = {part: nested}
    _check_keys(nested, Config, "", source)
    tp = _schema_types().get(key)
    if tp is None:  # a key below a value, e.g. tracking.iterations.more
        parts = key.split(".")
        types = _schema_types()
        leaf = next(k for k in (".".join(parts[:n]) for n in range(1, len(parts)))
                    if k in types and not is_section_type(types[k]))  # fmt: skip
        raise ConfigError(leaf, f"{source}: {leaf} is a value, not a section: write {leaf}=...")
    if _is_str_type(tp) and not isinstance(value, str) and not (value is None and tp is not str):
        # A path like 2024 or a name like 1e3 stays what the user typed.
        value = text.partition("=")[2].strip()
        nested = value
        for part in reversed(key.split(".")):
            nested = {part: nested}
    return _merge(tree, nested, Config, "", origins, source)


def _build(cls: type, data: Mapping[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            value = data[f.name]
            if is_section_type(hints[f.name]):
                value = _build(hints[f.name], value or {})
            kwargs[f.name] = value
    return cls(**kwargs)


def _build_config(tree: Mapping[str, Any], origins: Mapping[str, str], context: str) -> Config:
    try:
        return _build(Config, tree)
    except ConfigError as e:
        base_key = re.sub(r"\[\d+\]$", "", e.key)  # data.resize[0] was set as data.resize
        where = f"set in {origins[base_key]}" if base_key in origins else f"config: {context}"
        raise ConfigError(e.key, f"{e} ({where})") from None


def config_from_dict(
    data: Mapping[str, Any], overrides: Sequence[str] = (), *, source: str = "<dict>"
) -> Config:
    """A Config from a nested mapping (as ``config_to_dict`` returns), plus overrides."""
    _check_keys(data, Config, "", source)
    origins: dict[str, str] = {}
    tree = _merge({}, data, Config, "", origins, source)
    for text in overrides:
        tree = _apply_override(tree, text, origins)
    return _build_config(tree, origins, source)


def load_config(source: str | Path, overrides: Sequence[str] = ()) -> Config:
    """Load a config file (or packaged config by bare name), then apply ``overrides``.

    Raises FileNotFoundError for a missing file and ValueError (ConfigError where a key is to
    blame) for everything else, each naming the file or override at fault.
    """
    if isinstance(overrides, str):  # a lone "a.b=c" would otherwise be split into characters
        overrides = (overrides,)
    path = resolve_config_path(source)
    origins: dict[str, str] = {}
    tree = _load_file(path, (), origins)
    for text in overrides:
        tree = _apply_override(tree, text, origins)
    context = str(path) + (f" + {len(overrides)} override(s)" if overrides else "")
    config = _build_config(tree, origins, context)
    logger.debug("loaded config %s", context)
    return config


# ---------------------------------------------------------------------------------------------
# Writing.


class _Dumper(yaml.SafeDumper):
    """Safe YAML with short lists in flow style ([640, 480]) for readability."""


_Dumper.add_representer(
    list, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True)
)


def config_to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict of a Config (or section); tuples become lists."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            value = config_to_dict(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def config_to_yaml(config: Config) -> str:
    """The fully resolved config as YAML text (every key, schema order)."""
    body = yaml.dump(config_to_dict(config), Dumper=_Dumper, sort_keys=False, allow_unicode=True)
    return f"# gs3lam {__version__}: fully resolved configuration\n{body}"


def dump_config(config: Config, path: str | Path) -> Path:
    """Write the resolved config to ``path`` (folders created); ``load_config`` reads it back."""
    from gs3lam.io.atomic import atomic_write_text  # a killed run never leaves half a file

    path = Path(path)
    atomic_write_text(path, config_to_yaml(config))
    return path

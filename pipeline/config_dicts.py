"""Building the library's dataclass configs from plain dicts (e.g. one section of a YAML file).

The library reads no configuration file itself; a caller hands it a section, and this turns
the section into the config the library takes. It refuses what would otherwise be misread later:
a key the config does not know (a typo should fail loudly, naming the key and the known ones),
a value of the wrong type (`"1e-3"` as a string, a fractional epoch count, a NaN or infinite
number), and whatever the config's own checks refuse; every message names the section and key.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

from pipeline.errors import UserError

T = TypeVar("T")


class ConfigError(UserError, ValueError):
    """A settings section holds an unknown key or a value of the wrong type or range."""


def known_keys(cls: type, renames: dict[str, str] | None = None) -> list[str]:
    """The keys a section for `cls` may hold, spelled as the section spells them."""
    renames = renames or {}
    spelled = {field: key for key, field in renames.items()}
    return sorted(spelled.get(field.name, field.name) for field in dataclasses.fields(cls))


def reject_unknown_keys(values: dict, known, section: str) -> None:
    """ConfigError naming the first key of `values` that is not in `known`."""
    if not isinstance(values, dict):
        raise ConfigError(f"params section '{section}' must be a mapping of keys to values, "
                          f"got {values!r}")
    for key in values:
        if key not in known:
            raise ConfigError(f"params section '{section}': unknown key '{key}' "
                              f"(known: {sorted(known)})")


def config_from_dict(cls: type[T], values: dict[str, Any], section: str,
                     renames: dict[str, str] | None = None) -> T:
    """`cls(**values)`, type-checked, with params keys renamed (`renames`: key -> field name).

    Raises ConfigError naming `section` and the key for an unknown key, a value of the wrong
    type, or a value the config's own checks refuse.
    """
    renames = renames or {}
    values = values or {}
    reject_unknown_keys(values, known_keys(cls, renames), section)
    given = {renames.get(key, key) for key in values}
    spelled = {name: key for key, name in renames.items()}
    for config_field in dataclasses.fields(cls):
        required = (config_field.default is dataclasses.MISSING
                    and config_field.default_factory is dataclasses.MISSING)
        if required and config_field.init and config_field.name not in given:
            key = spelled.get(config_field.name, config_field.name)
            raise ConfigError(f"params section '{section}': missing key '{key}'")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in values.items():
        name = renames.get(key, key)
        kwargs[name] = checked_value(value, hints[name], f"{section}.{key}")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as error:
        if isinstance(error, ConfigError):
            raise
        raise ConfigError(f"params section '{section}': {error}") from error


def checked_value(value, hint, where: str):
    """`value` as the type `hint` wants it (lists become tuples), or ConfigError naming `where`.

    Integers are accepted where a float is wanted and integral floats where an int is; bools
    are never numbers; floats must be finite.
    """
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return checked_value(value, option, where)
            except ConfigError as error:
                errors.append(error)
        raise errors[0]
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(checked_value(item, args[0], f"{where}[{i}]") for i, item in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where} must be a list of {len(args)} values, got {list(value)}")
        return tuple(checked_value(item, arg, f"{where}[{i}]")
                     for i, (arg, item) in enumerate(zip(args, value)))
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, float) and math.isfinite(value) and value.is_integer():
            return int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be a whole number, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}"
                              + (" (a string: remove the quotes)" if isinstance(value, str) else ""))
        if not math.isfinite(value):
            raise ConfigError(f"{where} must be a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    # other types (a bare tuple, a Path) are the config's own to check; lists arrive as tuples
    return tuple(value) if isinstance(value, list) else value

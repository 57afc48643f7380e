"""Building the library's dataclass configs from plain dicts (e.g. one params.yaml section).

The library never reads params.yaml itself; a stage hands it a section, and this turns the
section into the config the library takes, refusing keys the config does not know (a typo in
params.yaml should fail loudly, naming the key, not be ignored).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


def config_from_dict(cls: type[T], values: dict[str, Any], section: str,
                     renames: dict[str, str] | None = None) -> T:
    """`cls(**values)`, with params keys renamed (`renames`: params key -> field name)."""
    renames = renames or {}
    fields = {field.name for field in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in (values or {}).items():
        name = renames.get(key, key)
        if name not in fields:
            known = sorted({k for k, v in renames.items() if v in fields} | fields - set(renames.values()))
            raise ValueError(f"params section '{section}': unknown key '{key}' (known: {known})")
        kwargs[name] = tuple(value) if isinstance(value, list) else value
    return cls(**kwargs)

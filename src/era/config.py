"""What every stage's config shares: field validators that name the bad field, and JSON round trips.

Each stage package owns its configs (``era.world.config``, ``era.forecast.config``, ``era.controllers.config``,
``era.retrieval.config``, ``era.train.config``, ``era.eval.config``, ``era.reproduce.config``); each is a
frozen dataclass whose ``__post_init__`` refuses out-of-range values with a
:class:`~era.errors.ConfigError` that names the field. Units: metres, seconds, m/s.
"""

from __future__ import annotations

import functools
import math
import typing
from dataclasses import asdict, fields, replace
from typing import Any

from era.errors import ConfigError


def require_positive(cfg: Any, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(name, value, "a finite number > 0")


def require_non_negative(cfg: Any, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ConfigError(name, value, "a finite number >= 0")


def require_integer(cfg: Any, minimum: int, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= minimum):
            raise ConfigError(name, value, f"an integer >= {minimum}")


def require_range(cfg: Any, name: str, lo: float = 0.0, hi: float = math.inf, positive: bool = True) -> None:
    value = getattr(cfg, name)
    ok = (
        isinstance(value, tuple)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)
        and lo <= value[0] <= value[1] <= hi
        and (not positive or value[0] > 0 or lo < 0)
    )
    if not ok:
        raise ConfigError(name, value, f"a pair (low, high) with {lo} <= low <= high <= {hi}")


def require_vector3(cfg: Any, name: str) -> None:
    value = getattr(cfg, name)
    if not (
        isinstance(value, tuple)
        and len(value) == 3
        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)
    ):
        raise ConfigError(name, value, "three finite numbers")


def require_probabilities(cfg: Any, name: str, n: int) -> None:
    value = getattr(cfg, name)
    ok = (
        isinstance(value, tuple)
        and len(value) == n
        and all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in value)
        and abs(sum(value) - 1.0) < 1e-6
    )
    if not ok:
        raise ConfigError(name, value, f"{n} non-negative probabilities summing to 1")


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config as plain JSON-ready data (tuples become lists)."""
    return asdict(cfg)


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild a (nested) config written by :func:`to_dict`; unknown keys are refused, a field the
    class renamed (its ``RENAMED_FIELDS``: old name -> new) is read under its new name, one it
    no longer has (its ``RETIRED_FIELDS``, a field that set nothing there) is dropped, and one added
    since with a default other than what the file's writer flew (its ``ABSENT_FIELDS``: name -> the
    value a file without it means) gets that value."""
    if not isinstance(data, dict):
        raise ConfigError(cls.__name__, data, "a mapping of fields")
    known = {f.name: f for f in fields(cls)}
    renamed = getattr(cls, "RENAMED_FIELDS", {})
    retired = getattr(cls, "RETIRED_FIELDS", ())
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        key = renamed.get(key, key) if key not in known else key
        if key not in known and key in retired:
            continue
        if key not in known:
            raise ConfigError(f"{cls.__name__}.{key}", value, f"one of the fields {', '.join(known)}")
        default = getattr(cls(), key) if _has_all_defaults(cls) else None
        optional = _optional_config(cls, key) if default is None and isinstance(value, dict) else None
        if hasattr(default, "__dataclass_fields__") or optional is not None:
            kwargs[key] = from_dict(optional or type(default), value)
        elif isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    for key, value in getattr(cls, "ABSENT_FIELDS", {}).items():
        kwargs.setdefault(key, value)
    return cls(**kwargs)


def _optional_config(cls: type, name: str) -> type | None:
    """The config class of a field annotated ``SomeConfig | None`` (None for any other field)."""
    hint = typing.get_type_hints(cls).get(name)
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if len(args) == 1 and hasattr(args[0], "__dataclass_fields__") else None


def _has_all_defaults(cls: type) -> bool:
    try:
        cls()
    except TypeError:
        return False
    return True


__all__ = ["from_dict", "replace", "to_dict", "require_integer", "require_non_negative", "require_positive",
           "require_probabilities", "require_range", "require_vector3"]


def cached_by_identity(fn, size: int = 64):
    """``fn`` memoised on the identity of its arguments (frozen configs, ``None``, flags), each held so that an id
    is not reused while its entry lives: for calls made every decision, where hashing a nested config costs more
    than the rest of the call. Equal configs made apart compute again; at ``size`` entries the memo starts afresh."""
    memo: dict[tuple, tuple] = {}

    @functools.wraps(fn)
    def wrapper(*args):
        key = tuple(map(id, args))
        hit = memo.get(key)
        if hit is not None and all(a is b for a, b in zip(hit[0], args)):
            return hit[1]
        if len(memo) >= size:
            memo.clear()
        value = fn(*args)
        memo[key] = (args, value)
        return value

    return wrapper

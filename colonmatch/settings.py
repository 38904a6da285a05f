"""Settings and records as JSON and back: the one round trip of every frozen dataclass on disk.

A stage's settings (nested frozen dataclasses) and its record are written with
:func:`to_dict` and read back with :func:`from_dict`, which rebuilds the same classes from
their type hints: ``from_dict(ReconSettings, to_dict(s)) == s``. That is what lets a result
be rerun from its own record (``colonmatch run CASE --config OLD/run.json``).

Reading is strict where a typo would silently change a run: a key the class does not have
is an error naming it; a key the record lacks takes the class default (records written by
an older version load). Values are checked by the classes' own ``__post_init__``.
"""

from __future__ import annotations

import dataclasses
import json
import numbers
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from colonmatch.errors import InputError

T = TypeVar("T")


def is_whole(value: Any) -> bool:
    """``value`` is an integer (numpy's too), not a bool: the test of every count and seed
    a settings class checks in its ``__post_init__``."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def to_dict(obj: Any) -> Any:
    """A frozen dataclass (nested ones, tuples, paths, numpy scalars in it) as plain JSON
    values, field order kept."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "ndim", 1) == 0:
        return obj.item()            # a numpy scalar
    return obj


def to_json(obj: Any, *, indent: int | None = 2) -> str:
    """:func:`to_dict` as JSON text (keys in field order, one trailing newline)."""
    return json.dumps(to_dict(obj), indent=indent) + "\n"


def from_dict(cls: type[T], data: Any, *, source: str | Path = "settings") -> T:
    """Rebuild ``cls`` (a dataclass) from :func:`to_dict`'s output.

    Raises:
        InputError: naming ``source`` and the key, for an unknown key or a value of the
            wrong type; the class's own check names the setting for a value out of range.
    """
    return _build(cls, data, str(source), path="")


def from_json(cls: type[T], text: str, *, source: str | Path = "settings") -> T:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(source, f"corrupt JSON ({exc})") from None
    return from_dict(cls, data, source=source)


def read_json(cls: type[T], path: str | Path, *, key: str | None = None) -> T:
    """``cls`` from the JSON file ``path`` (or from its member ``key``)."""
    path = Path(path)
    data = load_json(path)
    if key is not None:
        if not isinstance(data, dict) or key not in data:
            raise InputError(path, f"has no {key!r} member")
        data = data[key]
    return from_dict(cls, data, source=path)


def load_json(path: str | Path) -> Any:
    """The JSON value in the file ``path``.

    Raises:
        InputError: naming the file when it is missing, unreadable or not JSON.
    """
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "missing") from None
    except json.JSONDecodeError as exc:
        raise InputError(path, f"corrupt JSON ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"unreadable JSON ({exc})") from None


def _build(tp: Any, value: Any, source: str, path: str) -> Any:
    where = path or "the top level"
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise InputError(source, f"{where}: expected an object for {tp.__name__}, got {value!r}")
        hints = typing.get_type_hints(tp)
        names = {f.name for f in dataclasses.fields(tp) if f.init}
        unknown = sorted(set(value) - names)
        if unknown:
            raise InputError(source, f"{where}: unknown setting {unknown[0]!r} for {tp.__name__}; "
                             f"valid: {', '.join(sorted(names))}")
        kwargs = {k: _build(hints[k], v, source, f"{path}.{k}" if path else k)
                  for k, v in value.items()}
        try:
            return tp(**kwargs)
        except InputError:
            raise
        except (TypeError, ValueError) as exc:
            raise InputError(source, f"{where}: {exc}") from None
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        arms = typing.get_args(tp)
        if value is None:
            if type(None) in arms:
                return None
            raise InputError(source, f"{where}: null is not allowed")
        for arm in arms:             # the arm that takes the JSON value as it is (1 vs 1.0)
            if arm is not type(None) and _exact(arm, value):
                return _build(arm, value, source, path)
        for arm in arms:
            if arm is not type(None):
                try:
                    return _build(arm, value, source, path)
                except InputError:
                    continue
        raise InputError(source, f"{where}: {value!r} is not a {tp}")
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            raise InputError(source, f"{where}: {value!r} is not one of "
                             f"{', '.join(map(repr, typing.get_args(tp)))}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise InputError(source, f"{where}: expected a list, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_build(args[0], v, source, f"{path}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise InputError(source, f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_build(a, v, source, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise InputError(source, f"{where}: expected an object, got {value!r}")
        args = typing.get_args(tp)
        if not args:
            return value
        return {_key(args[0], k, source, where): _build(args[1], v, source, f"{path}[{k!r}]")
                for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(source, f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(source, f"{where}: expected a whole number, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(source, f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise InputError(source, f"{where}: expected text, got {value!r}")
        return value
    if tp is Path:
        if not isinstance(value, str):
            raise InputError(source, f"{where}: expected a path, got {value!r}")
        return Path(value)
    raise TypeError(f"colonmatch.settings cannot read a {tp!r} ({where})")


def _key(tp: Any, key: str, source: str, where: str) -> Any:
    """A JSON object's key (always text) as the key type of a ``dict[K, V]`` hint."""
    if tp is str or tp is Any:
        return key
    if tp is int:
        try:
            return int(key)
        except ValueError:
            raise InputError(source, f"{where}: key {key!r} is not a whole number") from None
    raise TypeError(f"colonmatch.settings cannot read {tp!r} keys ({where})")


def _exact(tp: Any, value: Any) -> bool:
    """``value`` is JSON's own spelling of ``tp`` (no conversion needed)."""
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, float)
    if tp is str:
        return isinstance(value, str)
    origin = typing.get_origin(tp)
    if origin is tuple:
        return isinstance(value, list)
    if dataclasses.is_dataclass(tp) or origin is dict or tp is dict:
        return isinstance(value, dict)
    return False

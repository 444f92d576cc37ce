"""Strict reading of TOML data files: every error names the file, the key and what was expected.

Airframe and mission files both go through ``Table``: a key is read once with its expected
type; at the end ``done()`` rejects whatever was not read (a typo), with the close names.
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any

import tomllib


class FileError(ValueError):
    """A data file that cannot be used; the message names the file and the key."""


def load(path: str | Path) -> "Table":
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise FileError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise FileError(f"{path}: not valid TOML: {e}") from None
    return Table(data, str(path), "")


class Table:
    """One TOML table being read; ``where`` is its dotted key path inside ``file``."""

    def __init__(self, data: dict[str, Any], file: str, where: str):
        self.data, self.file, self.where = data, file, where
        self._read: set[str] = set()

    def _key(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def error(self, key: str, message: str) -> FileError:
        return FileError(f"{self.file}: {self._key(key)}: {message}")

    def has(self, key: str) -> bool:
        return key in self.data

    def keys(self) -> list[str]:
        return list(self.data)

    def raw(self, key: str, default: Any = ...) -> Any:
        self._read.add(key)
        if key not in self.data:
            if default is ...:
                raise self.error(key, "missing (required)")
            return default
        return self.data[key]

    def number(self, key: str, default: Any = ..., minimum: float = -math.inf, maximum: float = math.inf) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(key, f"expected a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v) or not (minimum <= v <= maximum):
            raise self.error(key, f"expected a finite number in [{minimum:g}, {maximum:g}], got {v:g}")
        return v

    def vector(self, key: str, length: int, default: Any = ..., minimum: float = -math.inf) -> tuple[float, ...]:
        v = self.raw(key, default)
        if (not isinstance(v, (list, tuple)) or len(v) != length
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v)):
            raise self.error(key, f"expected a list of {length} numbers, got {v!r}")
        if any(not math.isfinite(x) or x < minimum for x in v):
            raise self.error(key, f"expected finite numbers >= {minimum:g}, got {v!r}")
        return tuple(float(x) for x in v)

    def string(self, key: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.error(key, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(key, f"expected one of {', '.join(choices)}; got {v!r}")
        return v

    def boolean(self, key: str, default: Any = ...) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"expected true or false, got {v!r}")
        return v

    def table(self, key: str, default: Any = ...) -> "Table":
        v = self.raw(key, {} if default is not ... else default)
        if not isinstance(v, dict):
            raise self.error(key, f"expected a table, got {v!r}")
        return Table(v, self.file, self._key(key))

    def tables(self, key: str) -> list["Table"]:
        """An array of tables (``[[key]]``); empty when absent."""
        v = self.raw(key, [])
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise self.error(key, "expected an array of tables ([[...]])")
        return [Table(x, self.file, f"{self._key(key)}[{i}]") for i, x in enumerate(v)]

    def done(self) -> None:
        """Raise on any key that was never read: a typo or a key this file kind does not have."""
        unknown = [k for k in self.data if k not in self._read]
        if unknown:
            k = unknown[0]
            near = difflib.get_close_matches(k, [*self._read], n=1)
            hint = f"; did you mean {near[0]!r}?" if near else f"; expected one of: {', '.join(sorted(self._read))}"
            raise self.error(k, f"unknown key{hint}")

"""Small strict readers of YAML/JSON input: the profile validator and the fault specs use them.

A leaf module (only :mod:`bench.errors` below it), so :mod:`bench.profiles` and :mod:`bench.faults`
can both import it without importing each other through it.

Every check raises :class:`bench.errors.ConfigError` naming the source, the dotted field and the reason.
No coercion: a string is never a number, a bool is never a number, an int field refuses 1.5.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, NoReturn

from bench.errors import ConfigError

MISSING: Any = object()


class FieldBound(float):
    """A bound taken from another field of the same document (``t_end_s > t_start_s``).

    Behaves as the float it is (same checks, same messages); the JSON Schema generator
    (:mod:`bench.profiles.json_schema`), which records every reader's constant bounds, leaves it out.
    """

    __slots__ = ()


def join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def type_name(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a float"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, (list, tuple)):
        return "a list"
    return type(v).__name__


class Ctx:
    """Where values come from (file path or '<string>'), for error messages."""

    __slots__ = ("source",)

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, reason: str) -> NoReturn:
        raise ConfigError(reason, source=self.source, field=path or None)

    def shape(self, path: str, schema: dict[str, Any]) -> None:
        """Declare the JSON Schema of a value at ``path`` that the caller checks by hand.

        A no-op when validating; the JSON Schema generator records it (the readers below declare
        their own shapes).
        """

    # --- scalar checks -------------------------------------------------------------------------
    def number(
        self,
        path: str,
        v: Any,
        *,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
        allow_inf: bool = False,
    ) -> float:
        if isinstance(v, bool):
            self.fail(path, f"expected a number, got a boolean ({str(v).lower()})")
        if isinstance(v, int):
            try:
                x = float(v)
            except OverflowError:
                self.fail(path, "number too large")
        elif isinstance(v, float):
            x = v
        else:
            self.fail(path, f"expected a number, got {type_name(v)}")
        if math.isnan(x):
            self.fail(path, "must be a number, got NaN")
        if math.isinf(x) and not allow_inf:
            self.fail(path, f"must be finite, got {x}")
        if gt is not None and not x > gt:
            self.fail(path, f"must be > {gt:g}, got {x:g}")
        if ge is not None and not x >= ge:
            self.fail(path, f"must be >= {ge:g}, got {x:g}")
        if lt is not None and not x < lt:
            self.fail(path, f"must be < {lt:g}, got {x:g}")
        if le is not None and not (x <= le or (allow_inf and x == math.inf)):
            self.fail(path, f"must be <= {le:g}{' (or .inf)' if allow_inf else ''}, got {x:g}")
        return x

    def integer(self, path: str, v: Any, *, ge: int | None = None, le: int | None = None) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(path, f"expected an integer, got {type_name(v)}")
        if ge is not None and v < ge:
            self.fail(path, f"must be >= {ge}, got {v}")
        if le is not None and v > le:
            self.fail(path, f"must be <= {le}, got {v}")
        return int(v)

    def boolean(self, path: str, v: Any) -> bool:
        if not isinstance(v, bool):
            self.fail(path, f"expected a boolean (true/false), got {type_name(v)}")
        return v

    def string(self, path: str, v: Any, *, nonempty: bool = False) -> str:
        if not isinstance(v, str):
            self.fail(path, f"expected a string, got {type_name(v)}")
        if nonempty and not v.strip():
            self.fail(path, "must not be empty")
        return v

    def choice(self, path: str, v: Any, allowed: Iterable[str]) -> str:
        allowed = tuple(allowed)
        if not isinstance(v, str) or v not in allowed:
            self.fail(path, f"must be one of {', '.join(allowed)}; got {v!r}")
        return v

    def sequence(self, path: str, v: Any, *, min_len: int = 0, max_len: int | None = None) -> list:
        if not isinstance(v, list):
            self.fail(path, f"expected a list, got {type_name(v)}")
        if len(v) < min_len:
            self.fail(path, f"must have at least {min_len} item(s), got {len(v)}")
        if max_len is not None and len(v) > max_len:
            self.fail(path, f"must have at most {max_len} items, got {len(v)}")
        return v

    def obj(self, path: str, v: Any, allowed: Iterable[str]) -> "Obj":
        return Obj(self, path, v, tuple(allowed))


class Obj:
    """A mapping under validation: rejects unknown keys up front, then reads fields by name."""

    __slots__ = ("ctx", "path", "data", "allowed")

    def __init__(self, ctx: Ctx, path: str, data: Any, allowed: tuple[str, ...]) -> None:
        self.ctx = ctx
        self.path = path
        self.allowed = allowed
        if not isinstance(data, dict):
            ctx.fail(path, f"expected a mapping, got {type_name(data)}")
        for k in data:
            if not isinstance(k, str) or k not in allowed:
                ctx.fail(
                    join(path, str(k)),
                    f"unknown key {k!r}; allowed keys: {', '.join(allowed)}",
                )
        self.data = data

    def at(self, key: str) -> str:
        return join(self.path, key)

    def has(self, key: str) -> bool:
        return key in self.data and self.data[key] is not None

    def raw(self, key: str, default: Any = MISSING) -> Any:
        if key in self.data:
            return self.data[key]
        if default is MISSING:
            self.ctx.fail(self.at(key), "missing required field")
        return default

    def _get(self, key: str, default: Any, nullable: bool) -> tuple[bool, Any]:
        v = self.raw(key, default)
        if v is None:
            if nullable or default is None:
                return True, None
            self.ctx.fail(self.at(key), "must not be null")
        return False, v

    def number(self, key: str, default: Any = MISSING, *, nullable: bool = False, **kw: Any) -> Any:
        done, v = self._get(key, default, nullable)
        return v if done else self.ctx.number(self.at(key), v, **kw)

    def integer(self, key: str, default: Any = MISSING, *, nullable: bool = False, **kw: Any) -> Any:
        done, v = self._get(key, default, nullable)
        return v if done else self.ctx.integer(self.at(key), v, **kw)

    def boolean(self, key: str, default: Any = MISSING) -> bool:
        done, v = self._get(key, default, False)
        return self.ctx.boolean(self.at(key), v)

    def string(self, key: str, default: Any = MISSING, *, nonempty: bool = False) -> Any:
        done, v = self._get(key, default, False)
        return self.ctx.string(self.at(key), v, nonempty=nonempty)

    def choice(self, key: str, allowed: Iterable[str], default: Any = MISSING) -> str:
        done, v = self._get(key, default, False)
        return self.ctx.choice(self.at(key), v, allowed)

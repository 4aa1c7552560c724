"""TOML scene files, first stage: tables whose keys are checked and values typed, transforms in
Mitsuba's order, and `$name` parameters.

tomllib reports no positions for values, so a message names the key path (`shapes[2].radius`)
where the XML reader names a line. Every key a reader does not ask for is reported by
Table.finish, so a misspelt key is an error, not a silently ignored setting.
"""

from __future__ import annotations

import math
import re

import numpy as np

from causticl.errors import InputError
from causticl.scene import transform as tf
from causticl.scene.checks import LoadContext, convert, one_line


class Table:
    """A TOML table with key checking: get_* mark keys as read; finish() reports the rest."""

    def __init__(self, ctx: LoadContext, data, path: str):
        if not isinstance(data, dict):
            raise InputError(f"{ctx.file}: {path or 'the document'} must be a table, not {type(data).__name__}")
        self.ctx, self.data, self.path, self.read = ctx, data, path, set()

    def sub(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def err(self, key: str | None, msg: str) -> InputError:
        where = self.sub(key) if key else (self.path or "top level")
        return InputError(one_line(f"{self.ctx.file}: {where}: {msg}"))

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default=None):
        self.read.add(key)
        return self.data.get(key, default)

    def number(self, key: str, default=None, *, positive: bool = False, nonnegative: bool = False):
        v = self.raw(key, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.err(key, f"expected a finite number, got {v!r}")
        if positive and not v > 0:
            raise self.err(key, f"{v} must be positive")
        if nonnegative and v < 0:
            raise self.err(key, f"{v} must not be negative")
        return float(v)

    def integer(self, key: str, default=None, *, minimum: int | None = None):
        v = self.raw(key, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(key, f"expected an integer, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.err(key, f"{v} must be at least {minimum}")
        return v

    def boolean(self, key: str, default=None):
        v = self.raw(key, default)
        if v is not None and not isinstance(v, bool):
            raise self.err(key, f"expected true or false, got {v!r}")
        return v

    def string(self, key: str, default=None, choices=None):
        v = self.raw(key, default)
        if v is None:
            return None
        if not isinstance(v, str):
            raise self.err(key, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.err(key, f"'{v}' must be one of {', '.join(choices)}")
        return v

    def vector(self, key: str, n: int = 3, default=None) -> np.ndarray | None:
        v = self.raw(key, default)
        if v is None:
            return None
        return vector_of(self, key, v, n)

    def color(self, key: str, default=None) -> np.ndarray | None:
        v = self.raw(key, default)
        if v is None:
            return None
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = [v, v, v]
        c = vector_of(self, key, v, 3)
        if (c < 0).any():
            raise self.err(key, f"colour {c.tolist()} has negative components")
        return c

    def table(self, key: str) -> "Table | None":
        v = self.raw(key)
        return None if v is None else Table(self.ctx, v, self.sub(key))

    def finish(self) -> None:
        unknown = [k for k in self.data if k not in self.read]
        if unknown:
            raise self.err(unknown[0], f"unknown key (known here: {', '.join(sorted(self.read)) or 'none'})")


def vector_of(t: Table, key: str, v, n: int) -> np.ndarray:
    if not isinstance(v, list) or len(v) != n or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
        raise t.err(key, f"expected a list of {n} numbers, got {v!r}")
    a = np.array(v, dtype=np.float64)
    if not np.isfinite(a).all():
        raise t.err(key, f"values must be finite, got {v!r}")
    return a


def transform_of(t: Table, key: str, *, uv: bool = False) -> np.ndarray | None:
    """A list of operations in Mitsuba order (the first is applied first)."""
    ops = t.raw(key)
    if ops is None:
        return None
    if not isinstance(ops, list):
        raise t.err(key, "expected a list of operations like [{scale = 2}, {rotate = [0, 1, 0], angle = 90}, {translate = [1, 2, 3]}]")
    m = np.eye(4)
    n = 2 if uv else 3
    for i, raw in enumerate(ops):
        op = Table(t.ctx, raw, f"{t.sub(key)}[{i}]")
        names = [k for k in ("translate", "scale", "rotate", "lookat", "matrix") if op.has(k)]
        if len(names) != 1:
            raise op.err(None, "each operation has exactly one of translate, scale, rotate, lookat, matrix")
        name = names[0]
        try:
            if name == "translate":
                v = op.vector("translate", n)
                m = tf.translate(np.append(v, 0.0) if uv else v) @ m
            elif name == "scale":
                s = op.raw("scale")
                if isinstance(s, (int, float)) and not isinstance(s, bool):
                    v = np.full(3, float(s))
                    if uv:
                        v[2] = 1.0
                else:
                    v = vector_of(op, "scale", s, n)
                    v = np.append(v, 1.0) if uv else v
                m = tf.scale(v) @ m
            elif name == "rotate":
                angle = op.number("angle")
                if angle is None:
                    raise op.err("angle", "rotate needs an angle in degrees")
                m = tf.rotate(op.vector("rotate", 3), angle) @ m
            elif name == "lookat":
                la = op.table("lookat")
                m = tf.lookat(la.vector("origin"), la.vector("target"), la.vector("up", default=[0, 1, 0])) @ m
                la.finish()
            else:
                mv = op.raw("matrix")
                flat = [x for row in mv for x in row] if isinstance(mv, list) and mv and isinstance(mv[0], list) else mv
                a = vector_of(op, "matrix", flat, 16).reshape(4, 4)
                m = a @ m
        except ValueError as e:
            raise op.err(name, str(e)) from None
        op.finish()
    if not np.isfinite(m).all():
        raise t.err(key, "the transform has a value that is not finite (a scale, rotation or translation of inf or NaN)")
    if not tf.is_affine(m):
        raise t.err(key, "the transform is not affine (last row must be 0 0 0 1)")
    return m


# A whole string value "$name" is replaced by the [params] value `name` (Mitsuba's `$name`).
_PARAM_REF = re.compile(r"^\$([A-Za-z_][A-Za-z0-9_]*)$")
_PARAM_TYPES = {bool: "bool", int: "int", float: "float", str: "str"}


def scene_params(ctx: LoadContext, declared, given: dict) -> dict:
    """[params] defaults overridden by the caller's values (param.NAME=VALUE), each converted to
    its default's type. A given name the file does not declare is an error, as for XML scenes."""
    if declared is None:
        declared = {}
    if not isinstance(declared, dict):
        raise InputError(f"{ctx.file}: params must be a table of name = default value")
    values = {}
    for name, default in declared.items():
        typ = _PARAM_TYPES.get(type(default))
        if typ is None or not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", name):
            raise InputError(f"{ctx.file}: params.{name}: a parameter is a name (letters, digits, _) with a number, boolean or string default")
        values[name] = default
    for name, value in given.items():
        if name not in values:
            raise InputError(f"param.{name}: {ctx.file} has no parameter ${name} (its parameters: {', '.join(sorted(values)) or 'none'})")
        values[name] = convert(f"param.{name}", value, _PARAM_TYPES[type(values[name])], False)
    return values


def substitute(ctx: LoadContext, value, params: dict, path: str):
    """`value` with every string "$name" replaced by params[name], recursively."""
    if isinstance(value, dict):
        return {k: substitute(ctx, v, params, f"{path}.{k}" if path else k) for k, v in value.items()}
    if isinstance(value, list):
        return [substitute(ctx, v, params, f"{path}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, str):
        m = _PARAM_REF.match(value)
        if m:
            if m.group(1) not in params:
                raise InputError(
                    f"{ctx.file}: {path}: uses the undefined parameter ${m.group(1)} (declare it in [params] or pass param.{m.group(1)}=VALUE)"
                )
            return params[m.group(1)]
    return value

"""Assembles one flat OpenCL C source from `kernels/`: includes resolved, conditionals evaluated.

Why our own pass instead of leaving it to the OpenCL compiler: the build-cache key must be the
source *after* includes (a header edit must invalidate it), the program must demonstrably carry no
code of a feature the scene lacks (tests grep the result), and a smaller source
compiles faster. Only conditional compilation and includes are handled here; macro expansion is
left to the device compiler. `#line` markers keep compiler messages pointing at the real files.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from causticl.errors import DeviceError
from causticl.paths import package_data_dir

_DIRECTIVE = re.compile(r"^\s*#\s*(\w+)\s*(.*)$")
_DEFINE = re.compile(r"^([A-Za-z_]\w*)(\([^)]*\))?\s*(.*)$")
_COMMENTS = re.compile(r'//[^\n]*|/\*.*?\*/|"(?:\\.|[^"\\])*"', re.S)
_PRAGMA_ONCE = re.compile(r"^\s*#\s*pragma\s+once\b", re.M)
_TOKEN = re.compile(r"\s*(?:(\d+[uUlL]*)|([A-Za-z_]\w*)|(&&|\|\||==|!=|<=|>=|<<|>>|[!()<>+\-*/%~&|^]))")


def kernels_dir() -> Path:
    return package_data_dir("kernels")


def _strip_comments(text: str) -> str:
    def repl(m: re.Match) -> str:
        s = m.group(0)
        if s.startswith('"'):
            return s
        return "\n" * s.count("\n") if s.startswith("/*") else ""

    return _COMMENTS.sub(repl, text)


def _join_continuations(lines: list[str]) -> list[tuple[int, str]]:
    out: list[tuple[int, str]] = []
    buf, start = "", 0
    for i, line in enumerate(lines, 1):
        if not buf:
            start = i
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        out.append((start, buf + line))
        buf = ""
    if buf:
        out.append((start, buf))
    return out


class _ExprError(ValueError):
    pass


def _eval_condition(expr: str, macros: dict[str, str]) -> bool:
    """Evaluates a `#if` expression over integer macros; undefined names are 0, as in C."""
    pos, parts = 0, []
    expr = expr.strip()
    while pos < len(expr):
        m = _TOKEN.match(expr, pos)
        if not m or m.end() == pos:
            if expr[pos:].strip() == "":
                break
            raise _ExprError(f"cannot evaluate '#if {expr}'")
        pos = m.end()
        num, ident, op = m.groups()
        if num:
            parts.append(str(int(num.rstrip("uUlL"))))
        elif ident == "defined":
            m2 = re.match(r"\s*\(?\s*([A-Za-z_]\w*)\s*\)?", expr[pos:])
            if not m2:
                raise _ExprError(f"bad defined() in '#if {expr}'")
            pos += m2.end()
            parts.append("1" if m2.group(1) in macros else "0")
        elif ident:
            val = macros.get(ident, "0").strip() or "1"
            if not re.fullmatch(r"-?\d+[uUlL]*", val):
                val = "1" if _eval_condition(val, macros) else "0"
            parts.append(str(int(val.rstrip("uUlL"))))
        else:
            parts.append({"&&": " and ", "||": " or ", "!": " not ", "/": "//"}.get(op, op))
    py = " ".join(parts)
    try:
        return bool(eval(py, {"__builtins__": {}}, {}))  # noqa: S307 - only digits and operators remain
    except Exception as exc:  # pragma: no cover - malformed kernel source is a developer error
        raise _ExprError(f"cannot evaluate '#if {expr}' ({exc})") from exc


@dataclass
class Assembled:
    source: str
    files: list[str] = field(default_factory=list)  # every file that went in, in include order


class _Conditionals:
    """The `#if` / `#elif` / `#else` / `#endif` state of one file.

    The stack holds (this branch active, some branch of this group already taken, parent active).
    """

    def __init__(self) -> None:
        self.stack: list[tuple[bool, bool, bool]] = []
        self.active = True

    def handle(self, d: str, rest: str, macros: dict[str, str]) -> bool:
        """Applies directive `d`; False when it is not a conditional."""
        if d in ("if", "ifdef", "ifndef"):
            if d == "if":
                cond = _eval_condition(rest, macros) if self.active else False
            else:
                cond = (rest.split()[0] in macros) == (d == "ifdef") if self.active else False
            self.stack.append((cond, cond, self.active))
            self.active = self.active and cond
        elif d == "elif":
            _, taken, parent = self.stack.pop()
            cond = (not taken) and parent and _eval_condition(rest, macros)
            self.stack.append((cond, taken or cond, parent))
            self.active = parent and cond
        elif d == "else":
            _, taken, parent = self.stack.pop()
            self.stack.append((not taken, True, parent))
            self.active = parent and not taken
        elif d == "endif":
            _, _, parent = self.stack.pop()
            self.active = parent
        else:
            return False
        return True


class _Preprocessor:
    """Includes and conditionals of one assembly: the macros defined so far, the headers already
    included, and the output lines."""

    def __init__(self, defines: dict[str, str | int], root: Path, generated: dict[str, str]) -> None:
        self.root = root
        self.generated = generated
        self.macros: dict[str, str] = {k: str(v) for k, v in defines.items()}
        self.seen: set[Path] = set()
        self.seen_generated: set[str] = set()
        self.out: list[str] = []
        self.files: list[str] = []

    def emit_path(self, path: Path) -> None:
        path = path.resolve()
        if path in self.seen:
            return
        try:
            text = path.read_text()
        except OSError as exc:
            raise DeviceError(f"kernel source {path}: {exc.strerror}") from exc
        # C semantics: only a header that says `#pragma once` is included once; a header
        # without it may be included again (the precision-generic manifold code is).
        if _PRAGMA_ONCE.search(text):
            self.seen.add(path)
        root = self.root.resolve()
        rel = path.relative_to(root).as_posix() if path.is_relative_to(root) else str(path)
        self.emit_text(path, text, rel)

    def emit_text(self, path: Path, text: str, rel: str) -> None:
        self.files.append(rel)
        lines = _join_continuations(_strip_comments(text).split("\n"))
        cond = _Conditionals()
        need_line = True
        for lineno, line in lines:
            m = _DIRECTIVE.match(line)
            if m:
                d, rest = m.group(1), m.group(2).strip()
                try:
                    if cond.handle(d, rest, self.macros):
                        need_line = True
                        continue
                except IndexError as exc:
                    raise DeviceError(f"{rel}:{lineno}: unbalanced #{d}") from exc
                except _ExprError as exc:
                    raise DeviceError(f"{rel}:{lineno}: {exc}") from exc
                if not cond.active:
                    continue
                if d == "include":
                    self.include(path, rest.strip('"<>'), rel, lineno)
                    need_line = True
                    continue
                if d == "pragma" and rest.startswith("once"):
                    continue
                self.directive(d, rest, rel, lineno)
            if not cond.active or not line.strip():
                need_line = True
                continue
            if need_line:
                self.out.append(f'#line {lineno} "{rel}"')
                need_line = False
            self.out.append(line.rstrip())
        if cond.stack:
            raise DeviceError(f"{rel}: unterminated #if")

    def include(self, path: Path, inc: str, rel: str, lineno: int) -> None:
        """An `#include`: generated text first, then beside the including file, then the root."""
        if inc in self.generated:
            if inc not in self.seen_generated:
                self.seen_generated.add(inc)
                self.emit_text(self.root / inc, self.generated[inc], inc)
            return
        cand = (path.parent / inc) if (path.parent / inc).exists() else (self.root / inc)
        if not cand.exists():
            raise DeviceError(f"{rel}:{lineno}: included file '{inc}' not found")
        self.emit_path(cand)

    def directive(self, d: str, rest: str, rel: str, lineno: int) -> None:
        """The directives kept in the output that still change what follows (#define, #undef),
        and #error; anything else passes to the device compiler untouched."""
        if d == "define":
            dm = _DEFINE.match(rest)
            if dm:
                self.macros[dm.group(1)] = dm.group(3) if dm.group(2) is None else "1"
        elif d == "undef":
            self.macros.pop(rest.split()[0], None)
        elif d == "error":
            raise DeviceError(f"{rel}:{lineno}: #error {rest}")


def assemble(
    entries: list[str | tuple[str, str]],
    defines: dict[str, str | int],
    root: Path | None = None,
    generated: dict[str, str] | None = None,
) -> Assembled:
    """Flattens `entries` into one source with conditionals resolved.

    An entry is a path relative to `root`, or a (name, text) pair for generated source (a test
    kernel, a probe) whose includes resolve against `root`. `generated` maps include names to
    host-generated text (the scene argument list), found before the files on disk.
    """
    root = root or kernels_dir()
    pre = _Preprocessor(defines, root, generated or {})
    for e in entries:
        if isinstance(e, tuple):
            pre.emit_text(root / e[0], e[1], e[0])
        else:
            p = Path(e)
            pre.emit_path(p if p.is_absolute() else root / p)
    return Assembled("\n".join(pre.out) + "\n", pre.files)

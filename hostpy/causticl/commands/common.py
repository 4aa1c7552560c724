"""What the subcommands share: exit statuses, --set parsing, loading the scene a command names,
the --allow-outside-paths option, and writing JSON results."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from causticl.errors import DeviceError, InputError
from causticl.imageio import json_default
from causticl.paths import new_file_mode
from causticl.scene import load_scene

# Exit statuses of the `causticl` command.
EXIT_OK = 0
EXIT_INPUT = InputError.exit_code  # bad usage or input
EXIT_DEVICE = DeviceError.exit_code  # device or kernel-build failure
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell's convention; the partial results are written



def parse_sets(items: list[str] | None) -> dict[str, str]:
    """--set KEY=VALUE options as a dict of overrides."""
    out = {}
    for it in items or []:
        key, sep, value = it.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set {it}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


def load_scene_from_args(args):
    """The scene a command names: args.scene, with --width/--height/--set/--allow-outside-paths
    where the command has them."""
    kw = {}
    if getattr(args, "width", None) is not None:
        kw["width"] = args.width
    if getattr(args, "height", None) is not None:
        kw["height"] = args.height
    return load_scene(args.scene, allow_outside_paths=getattr(args, "allow_outside_paths", False), **kw, **parse_sets(getattr(args, "set", None)))


def add_allow_outside_paths(parser) -> None:
    parser.add_argument(
        "--allow-outside-paths",
        action="store_true",
        help="let the scene refer to files outside its folder (absolute paths, or .. leading out of it)",
    )


def write_json(path, obj) -> Path:
    """Writes `obj` as indented JSON, atomically (temp file, then rename); numpy values allowed."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}-")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2, default=json_default)
            f.write("\n")
        os.chmod(tmp, new_file_mode())
        os.replace(tmp, path)
    except BaseException:  # a failed rename (path is a folder), Ctrl-C: no temp file is left
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def check_frame_pattern(pattern: str) -> None:
    """A sequence's output names one file per frame: a %-pattern with exactly one frame number."""
    if "%" not in pattern:
        raise InputError(f"-o {pattern}: a sequence needs a pattern with a frame number, e.g. out_%04d.exr")
    try:
        pattern % 0
    except (TypeError, ValueError) as e:
        raise InputError(f"-o {pattern}: not a pattern with one frame number such as %04d ({e})") from None

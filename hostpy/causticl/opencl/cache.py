"""Where causticl keeps what it builds: program binaries, and PoCL's own kernel cache beside them.

Entries are written atomically (temp file, then rename) and carry a checksum, so that two
renders started at once on a fresh cache cannot corrupt it and a truncated entry is rebuilt.
Builds hold a shared lock on a file beside the cache's folders (build_lock) while PoCL compiles
into its folder, and clear() takes it exclusively: a `causticl cache clear` waits for the builds
in progress instead of pulling PoCL's files from under them.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: no locking, the build's retry from source still applies
    fcntl = None

CACHE_ENV = "CAUSTICL_CACHE_DIR"
_MAGIC = b"CAUSTICL-PROGRAM-1\n"
LOCK_NAME = "build.lock"
# How long clear() waits for builds in progress before it clears anyway.
CLEAR_WAIT_S = 600.0


def cache_root() -> Path:
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "causticl"


def programs_dir() -> Path:
    return cache_root() / "programs"


def pocl_dir() -> Path:
    return cache_root() / "pocl"


def configure_pocl_cache() -> None:
    """Points PoCL's kernel cache into ours unless the user chose one. Must run before PoCL starts."""
    if "POCL_CACHE_DIR" not in os.environ:
        os.environ["POCL_CACHE_DIR"] = str(pocl_dir())


def program_key(parts: list[str]) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p.encode())
        h.update(b"\0")
    return h.hexdigest()


def load_binary(key: str) -> bytes | None:
    """The cached binary for `key`, or None; a corrupt entry is removed so that it is rebuilt."""
    path = programs_dir() / key[:2] / f"{key}.bin"
    try:
        data = path.read_bytes()
    except OSError:
        return None
    head = len(_MAGIC) + 32
    if len(data) > head and data.startswith(_MAGIC):
        digest, payload = data[len(_MAGIC) : head], data[head:]
        if hashlib.sha256(payload).digest() == digest:
            return payload
    try:
        path.unlink()
    except OSError:
        pass
    return None


def store_binary(key: str, binary: bytes) -> None:
    """Best effort: a cache that cannot be written (read-only, full, not a folder) costs a
    rebuild next time, never the render."""
    folder = programs_dir() / key[:2]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-")
    except OSError:
        return
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(_MAGIC + hashlib.sha256(binary).digest() + binary)
        os.replace(tmp, folder / f"{key}.bin")
    except OSError:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def _tree_size(path: Path) -> tuple[int, int]:
    files = size = 0
    if path.is_dir():
        for p in path.rglob("*"):
            try:
                if p.is_file():
                    size += p.stat().st_size
                    files += 1
            except OSError:  # removed meanwhile (a render renaming its temp file into place)
                pass
    return files, size


def info() -> dict:
    """What clear() would remove: the program entries and causticl's PoCL folder. `pocl_in_use`
    is where this process's PoCL keeps its kernels; when the user pointed POCL_CACHE_DIR
    elsewhere, that folder is theirs and neither counted nor cleared."""
    nprog = len(list(programs_dir().rglob("*.bin"))) if programs_dir().is_dir() else 0
    _, psize = _tree_size(programs_dir())
    pfiles, pocl_size = _tree_size(pocl_dir())
    return {
        "path": str(cache_root()),
        "programs": nprog,
        "program_bytes": psize,
        "pocl_path": str(pocl_dir()),
        "pocl_in_use": os.environ.get("POCL_CACHE_DIR", str(pocl_dir())),
        "pocl_files": pfiles,
        "pocl_bytes": pocl_size,
        "total_bytes": psize + pocl_size,
    }


@contextmanager
def build_lock(exclusive: bool = False, wait_s: float | None = None):
    """A lock on the cache: shared for builds, exclusive for clear(). Without a writable cache
    folder (or without fcntl) it locks nothing: the cache is best effort."""
    f = None
    try:
        cache_root().mkdir(parents=True, exist_ok=True)
        f = open(cache_root() / LOCK_NAME, "a+b")
    except OSError:
        f = None
    try:
        if f is not None and fcntl is not None:
            mode = fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH
            if wait_s is None:
                fcntl.flock(f, mode)
            else:
                deadline = time.monotonic() + wait_s
                while True:
                    try:
                        fcntl.flock(f, mode | fcntl.LOCK_NB)
                        break
                    except OSError:
                        if time.monotonic() > deadline:
                            break
                        time.sleep(0.1)
        yield
    finally:
        if f is not None:
            f.close()  # releases the lock


def clear() -> int:
    """Removes every cached program once the builds in progress have ended; returns the bytes freed."""
    with build_lock(exclusive=True, wait_s=CLEAR_WAIT_S):
        freed = info()["total_bytes"]
        for d in (programs_dir(), pocl_dir()):
            shutil.rmtree(d, ignore_errors=True)
    return freed

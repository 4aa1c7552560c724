"""Checkpoints of a render in progress: the accumulated film and the method's counters, written
atomically (temp file, then rename), so a killed render loses at most one interval of work and
`--resume` continues to the same image as an uninterrupted run of the same spp and seed."""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from causticl.errors import InputError

FORMAT = "causticl-checkpoint-1"
# What a checkpoint must agree on with the render that resumes it.
IDENTITY_KEYS = ("scene", "method", "seed", "width", "height", "features")


def checkpoint_path(output: str | os.PathLike) -> Path:
    p = Path(output)
    return p.with_name(p.name + ".ckpt.npz")


def save(path: Path, film, integrator_state: dict, identity: dict, elapsed_s: float) -> None:
    meta = {"format": FORMAT, "identity": identity, "elapsed_s": elapsed_s, "spp": film.spp, "nonfinite": film.nonfinite}
    arrays = {f"film_{k}": np.asarray(v) for k, v in film.state().items() if isinstance(v, np.ndarray)}
    arrays.update({f"integ_{k}": np.asarray(v) for k, v in integrator_state.items()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
        os.replace(tmp, path)
    except BaseException:  # also Ctrl-C while writing: no half-written temp file is left behind
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load(path: Path, identity: dict) -> tuple[dict, dict, float]:
    """(film state, integrator state, elapsed seconds) of a checkpoint that matches `identity`."""
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            film = {k[5:]: z[k] for k in z.files if k.startswith("film_")}
            integ = {k[6:]: z[k] for k in z.files if k.startswith("integ_")}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:  # truncated or not a checkpoint
        raise InputError(f"--resume: {path} is not a readable causticl checkpoint ({exc})") from exc
    if not isinstance(meta, dict) or not isinstance(meta.get("identity"), dict) or not all(k in meta for k in ("spp", "nonfinite", "elapsed_s")):
        raise InputError(f"--resume: {path} is not a readable causticl checkpoint (its description is incomplete)")
    if meta.get("format") != FORMAT:
        raise InputError(f"--resume: {path} has format {meta.get('format')!r}, expected {FORMAT!r}")
    for k in IDENTITY_KEYS:
        if meta["identity"].get(k) != identity.get(k):
            raise InputError(f"--resume: {path} was made with {k}={meta['identity'].get(k)!r}, this render has {identity.get(k)!r}")
    film["spp"], film["nonfinite"] = meta["spp"], meta["nonfinite"]
    return film, integ, float(meta["elapsed_s"])

"""Checkpoints of a render in progress: the accumulated film and the method's counters (of every
device of a group), written atomically (temp file, then rename), so a killed render loses at
most one interval of work and `--resume` continues to the same image as an uninterrupted run of
the same spp and seed.

A checkpoint names what it was rendered from by content: the scene model's parts hashed, and
every parameter that changes the estimator, so that a resume of an edited scene or with other
parameters is refused with the part that changed instead of blending two images."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from causticl.errors import InputError
from causticl.paths import new_file_mode
from causticl.scene.limits import one_line

FORMAT = "causticl-checkpoint-2"
# What a checkpoint must agree on with the render that resumes it: these keys, then `params` (the
# estimator's parameters, by name) and `content` (a hash of each part of the scene model).
IDENTITY_KEYS = ("scene", "method", "seed", "width", "height", "features", "frame")
# The parts of the scene model hashed into `content`.
CONTENT_PARTS = ("camera", "shapes", "materials", "emitters", "animation")
# Fields of the render settings that are budgets or named elsewhere in the identity, not
# parameters of the estimator: a resume may raise the budget.
NOT_ESTIMATOR = ("spp", "time", "method", "seed")


def _feed(h, obj) -> None:
    """Feeds a canonical serialisation of a model value into the hash `h`."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(f"<{type(obj).__name__}".encode())
        for f in dataclasses.fields(obj):
            if f.name in ("source", "warnings"):
                continue  # where a value came from, for messages: not what is rendered
            h.update(f.name.encode())
            _feed(h, getattr(obj, f.name))
            if f.name == "filename" and isinstance(getattr(obj, f.name), str) and os.path.isfile(getattr(obj, f.name)):
                h.update(hashlib.sha256(Path(getattr(obj, f.name)).read_bytes()).digest())
        h.update(b">")
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(f"a{a.dtype.str}{a.shape}".encode() + a.tobytes())
    elif isinstance(obj, (list, tuple)):
        h.update(f"l{len(obj)}".encode())
        for x in obj:
            _feed(h, x)
    elif isinstance(obj, dict):
        h.update(f"d{len(obj)}".encode())
        for k in sorted(obj, key=str):
            _feed(h, k)
            _feed(h, obj[k])
    else:
        h.update(f"{type(obj).__name__}:{obj!r};".encode())


def content_hash(obj) -> str:
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()[:24]


def estimator_params(scene, method: str) -> dict:
    """The scene's parameters that change the estimator of `method`, by name: the render
    settings, the SMS settings for the manifold-walk methods, the reuse settings for reuse."""
    out = {}
    sections = ("render",) + (("sms",) if method != "pt" else ()) + (("reuse",) if method == "reuse" else ())
    for section in sections:
        obj = getattr(scene, section)
        for f in dataclasses.fields(obj):
            if section == "render" and f.name in NOT_ESTIMATOR:
                continue
            v = getattr(obj, f.name)
            out[f"{section}.{f.name}"] = v.item() if isinstance(v, np.generic) else v
    return out


def render_identity(scene, method: str, seed: int, features: list[str]) -> dict:
    """What a checkpoint of this render must match to be resumed by it."""
    return {
        "scene": scene.name,
        "method": method,
        "seed": int(seed),
        "width": scene.width,
        "height": scene.height,
        "features": list(features),
        "frame": int(scene.frame),
        "params": estimator_params(scene, method),
        "content": {part: content_hash(getattr(scene, part)) for part in CONTENT_PARTS},
    }


def checkpoint_path(output: str | os.PathLike) -> Path:
    p = Path(output)
    return p.with_name(p.name + ".ckpt.npz")


def save(path: Path, film, integrator_states: list[dict], identity: dict, elapsed_s: float) -> None:
    """integrator_states: the counters of each session (one per device of a group)."""
    meta = {"format": FORMAT, "identity": identity, "elapsed_s": elapsed_s, "spp": film.spp, "nonfinite": film.nonfinite, "sessions": len(integrator_states)}
    arrays = {f"film_{k}": np.asarray(v) for k, v in film.state().items() if isinstance(v, np.ndarray)}
    for i, state in enumerate(integrator_states):
        arrays.update({f"integ{i}_{k}": np.asarray(v) for k, v in state.items()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
        os.chmod(tmp, new_file_mode())
        os.replace(tmp, path)
    except BaseException:  # also Ctrl-C while writing: no half-written temp file is left behind
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _differences(saved: dict, identity: dict) -> str | None:
    """What differs between a checkpoint's identity and this render's, in words; None if nothing."""
    for k in IDENTITY_KEYS:
        if saved.get(k) != identity.get(k):
            return f"was made with {k}={saved.get(k)!r}, this render has {identity.get(k)!r}"
    params, mine = saved.get("params") or {}, identity["params"]
    changed = [f"{k}={params.get(k)!r} (now {mine.get(k)!r})" for k in sorted(set(params) | set(mine)) if params.get(k) != mine.get(k)]
    if changed:
        return "was made with other parameters: " + ", ".join(changed)
    content = saved.get("content") or {}
    parts = [p for p in CONTENT_PARTS if content.get(p) != identity["content"][p]]
    if parts:
        return f"was made from another scene: its {', '.join(parts)} changed since (the content hash differs)"
    return None


def split_states(integ: dict, sessions: int) -> list[dict]:
    """The per-session counters of a checkpoint (keys integ<i>_<name>) as a list of dicts."""
    out: list[dict] = [{} for _ in range(sessions)]
    for k, v in integ.items():
        i, _, name = k.partition("_")
        if i.isdigit() and int(i) < sessions:
            out[int(i)][name] = v
    return out


def load(path: Path, identity: dict) -> tuple[dict, list[dict], float]:
    """(film state, the integrator state of each saved session, elapsed seconds) of a checkpoint
    that matches `identity`."""
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            film = {k[5:]: z[k] for k in z.files if k.startswith("film_")}
            integ = {k[5:]: z[k] for k in z.files if k.startswith("integ")}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:  # truncated or not a checkpoint
        raise InputError(f"--resume: {path} is not a readable causticl checkpoint ({exc})") from exc
    if not isinstance(meta, dict) or not isinstance(meta.get("identity"), dict) or not all(k in meta for k in ("spp", "nonfinite", "elapsed_s")):
        raise InputError(f"--resume: {path} is not a readable causticl checkpoint (its description is incomplete)")
    if meta.get("format") != FORMAT:
        raise InputError(f"--resume: {path} has format {meta.get('format')!r}, expected {FORMAT!r}")
    diff = _differences(meta["identity"], identity)
    if diff is not None:
        raise InputError(one_line(f"--resume: {path} {diff}; render without --resume to start over"))
    film["spp"], film["nonfinite"] = meta["spp"], meta["nonfinite"]
    return film, split_states(integ, int(meta.get("sessions", 1))), float(meta["elapsed_s"])

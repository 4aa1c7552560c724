"""A subprocess that renders mutated scenes for the hostile-input property test
(tests/rendering/test_api_boundary.py), so that a crash of the renderer fails the test that
found it instead of killing pytest.

Protocol: length-prefixed pickles on stdin/stdout. A request is (scene name, method, edits),
edits a list of (path, value) applied to a freshly loaded 8x6 scene: a path is a tuple of
attribute names and list indices from the Scene (("camera", "fov"), ("shapes", 1, "radius")),
or () to replace the scene itself. The reply is ("ok", nonfinite_samples, image finite and
non-negative), ("InputError", message) or ("other", exception type, message).
"""

from __future__ import annotations

import pickle
import struct
import sys
import warnings

WIDTH, HEIGHT = 8, 6


def read_msg(stream):
    head = stream.read(4)
    if len(head) < 4:
        return None
    (n,) = struct.unpack("<I", head)
    return pickle.loads(stream.read(n))


def write_msg(stream, obj) -> None:
    data = pickle.dumps(obj)
    stream.write(struct.pack("<I", len(data)) + data)
    stream.flush()


def apply_edit(scene, path, value):
    if not path:
        return value
    target = scene
    for step in path[:-1]:
        target = target[step] if isinstance(step, int) else getattr(target, step)
    last = path[-1]
    if isinstance(last, int):
        target[last] = value
    else:
        setattr(target, last, value)
    return scene


def handle(request):
    import numpy as np

    import causticl

    name, method, edits = request
    scene = causticl.load_scene(name, width=WIDTH, height=HEIGHT)
    for path, value in edits:
        try:
            scene = apply_edit(scene, path, value)
        except (AttributeError, IndexError, KeyError, TypeError):
            pass  # an edit inside what an earlier edit replaced: nothing to edit
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = causticl.render(scene, method=method, spp=1, progress=False)
    except causticl.InputError as e:
        return ("InputError", str(e))
    except Exception as e:  # noqa: BLE001  (the property: only InputError may escape)
        return ("other", type(e).__name__, str(e))
    img = result.image
    return ("ok", int(result.stats["nonfinite_samples"]), bool(np.isfinite(img).all() and (img >= 0).all()))


def main() -> None:
    out = sys.stdout.buffer
    sys.stdout = sys.stderr  # progress or log lines must not corrupt the protocol
    while True:
        request = read_msg(sys.stdin.buffer)
        if request is None:
            return
        write_msg(out, handle(request))


if __name__ == "__main__":
    main()

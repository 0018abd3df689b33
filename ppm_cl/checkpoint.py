"""Checkpoints: the full progressive state and the options that shaped it, in one ``.npz``.

:func:`save` writes atomically (a per-process temporary file next to the target, fsync, rename),
so a save that dies mid-write leaves the previous checkpoint intact. The archive is compressed
(zip deflate). :func:`load` rebuilds a :class:`~ppm_cl.render.Renderer` from it: the scene file
the checkpoint names, the options it recorded, the device set it ran on (unless another is asked
for), and the state, so the render continues bit-identically on the same devices.

On resume only the options marked ``resume=True`` in :mod:`.options` (termination and output
options) may differ from the checkpoint's; any other given value that differs is refused,
naming the option and both values. Checkpoints written before the option table (``kernel`` for
``radiance_kernel``, the ``pppm``/``ppm`` schedule names) load through the table's aliases.
"""
from __future__ import annotations

import json
import os
import secrets
import zipfile
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np

from . import __version__
from .errors import PpmClError
from .options import canonical_names, check_value, resume_conflicts
from .progressive import ProgressiveState


class CheckpointError(PpmClError, ValueError):
    """A checkpoint that cannot be read, or a resume that would change what shaped the estimate."""


def save(r, path: str | os.PathLike) -> Path:
    """Write ``r``'s state to ``path`` atomically; returns the path."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    meta = {"scene": str(Path(r.scene.path).resolve()), "options": asdict(r.options), "elapsed": r.elapsed,
            "version": __version__, "devices": [d.device.name.strip() for d in r.devices]}
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, __meta__=np.array(json.dumps(meta, default=list)), **r.state.arrays())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read(path: str | os.PathLike) -> tuple[dict, ProgressiveState]:
    """(metadata, state) of a checkpoint; :class:`CheckpointError` naming the file otherwise."""
    try:
        with open(path, "rb") as f:
            if not zipfile.is_zipfile(f):
                raise ValueError("not a .npz archive: empty, truncated or another kind of file")
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            arrays = {k: z[k] for k in z.files if k != "__meta__"}
        state = ProgressiveState.from_arrays(arrays)
        meta["options"], meta["elapsed"], meta["scene"] = dict(meta["options"]), float(meta["elapsed"]), meta["scene"]
    except KeyError as err:
        what = str(err.args[0]).split(" is not a file in the archive")[0]
        raise CheckpointError(f"checkpoint {path}: not a ppm-cl checkpoint (no {what!r})") from None
    except (OSError, EOFError, ValueError, TypeError, zipfile.BadZipFile, zlib.error) as err:
        raise CheckpointError(f"checkpoint {path}: cannot be read ({type(err).__name__}: {err})") from None
    return meta, state


def load(path: str | os.PathLike, device=None, **options):
    """A :class:`~ppm_cl.render.Renderer` that continues the checkpointed render. ``options``
    may change only what ends the render or what it writes (see the module docstring)."""
    from .render import Renderer
    from .scene.format import SceneError
    from .limits import ResourceError
    meta, state = read(path)
    recorded = canonical_names({k: v for k, v in meta["options"].items() if v is not None}, f"checkpoint {path}")
    bad = resume_conflicts(recorded, options)
    if bad:
        raise CheckpointError(f"--resume {path}: these options shaped the estimate and cannot change on resume: "
                              + "; ".join(bad) + " (leave them out, or start a new render)")
    values = {k: check_value(k, v, f"checkpoint {path}: option") for k, v in recorded.items()}
    values.update(canonical_names(options, "render option"))
    if device is None and not os.environ.get("PPM_CL_DEVICE") and meta.get("devices"):
        device = ",".join(meta["devices"])      # the same device set: bit-identical continuation
    from .options import RenderOptions
    try:
        r = Renderer(meta["scene"], RenderOptions(**values), device, state=state)
    except (SceneError, ResourceError):
        raise                                           # they name the scene file / the numbers
    except ValueError as err:
        raise CheckpointError(f"checkpoint {path}: {err}") from None
    r.elapsed = meta["elapsed"]
    return r

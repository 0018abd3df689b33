"""Checkpoints: the full progressive state and the options that shaped it, in one ``.npz``.

:func:`save` writes atomically (a per-process temporary file next to the target, fsync, rename),
so a save that dies mid-write leaves the previous checkpoint intact. The final checkpoint's
archive deflates the arrays that compress (:func:`write_npz`); any ``.npz`` reader loads it. :func:`load` rebuilds a :class:`~ppm_cl.render.Renderer` from it: the scene file
the checkpoint names, the options it recorded, the device set it ran on (unless another is asked
for), and the state, so the render continues bit-identically on the same devices.

On resume only the options marked ``resume=True`` in :mod:`.options` (termination and output
options) may differ from the checkpoint's; any other given value that differs is refused,
naming the option and both values. Checkpoints written before the option table (``kernel`` for
``radiance_kernel``, the ``pppm``/``ppm`` schedule names) load through the table's aliases.
"""
from __future__ import annotations

import hashlib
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


#: Checkpoint arrays of the sensors' state (``SensorStats.arrays``) carry this prefix.
SENSOR_PREFIX = "sensor__"
#: ... and those of guided emission's learnt selection (``GuidedEmission.arrays``) this one.
GUIDED_PREFIX = "guided__"
#: ... and the device's partial sums not yet added into the float64 ones (``Progressive.pending_arrays``;
#: the state arrays are then ``Progressive.committed``'s) this one.
PENDING_PREFIX = "pending__"


class CheckpointError(PpmClError, ValueError):
    """A checkpoint that cannot be read, or a resume that would change what shaped the estimate."""


#: A member is deflated when a sample of it shrinks to less than this fraction (:func:`write_npz`).
#: 0.25, not 0.8: the zeros and constant radii (to ~0.5 %) and the counts (~14 %) deflate in a few
#: ms each, but ``direct_sum`` after one pass (float32 values in float64: ~48 %) took 58 ms of the
#: first image's 0.23 s checkpoint to save 2.4 MB at 512x384, a write the page cache takes in ~2 ms.
DEFLATE_BELOW = 0.25
#: zlib level of the deflated members (:func:`write_npz`): 1, not zlib's default 6. At 512x384 after
#: 1 pass of smallppm the 20 deflated members (constant radii and zero sums, 1.6-4.7 MB each, and
#: the counts) take 73 ms at level 1 against 162 ms at level 6 (the constants 2.2 vs 4.7 ms per
#: 1.6 MB, the counts 8 vs 44 ms) and come to 50.79 against 50.58 MB of archive (+0.4 %), the
#: stored sums being most of it (docs/performance.md, start-up).
DEFLATE_LEVEL = 1


def _deflates(a: np.ndarray) -> bool:
    """Whether deflating ``a`` pays: zlib (level 1) on 16 evenly spaced 4 KiB pieces of its bytes
    shrinks them below :data:`DEFLATE_BELOW` of their size. Arrays of zeros, constant radii and
    integer counts do (to a few per cent); the per-pass float64 sums of noisy data do not (about
    0.94 at level 6, for ~40 ms per MB of compression)."""
    b = np.ascontiguousarray(a).reshape(-1).view(np.uint8)
    if b.size <= 64 << 10:
        sample = b.tobytes()
    else:
        starts = np.linspace(0, b.size - 4096, 16).astype(np.int64)
        sample = b"".join(b[s:s + 4096].tobytes() for s in starts)
    return len(sample) > 0 and len(zlib.compress(sample, 1)) < DEFLATE_BELOW * len(sample)


def write_npz(f, arrays: dict, compress: bool) -> None:
    """``arrays`` as an ``.npz`` archive (what ``np.savez`` writes, readable by ``np.load``) on the
    open binary file ``f`` (a value may be a callable that returns the array: it is called when
    that member is written, so such arrays need not all be in memory at once). With ``compress``
    each member that :func:`_deflates` is zip-deflated (at :data:`DEFLATE_LEVEL`;
    ``np.savez_compressed`` uses zlib's default, 6) and the others are stored: at 512x384 the nine
    per-pass sums of noisy float64 shrink by 6 % for 2.1 s of compression (docs/performance.md),
    while the zeros and constants, most of the gain, take milliseconds."""
    import time
    stamp = time.localtime(time.time())[:6]
    with zipfile.ZipFile(f, mode="w", allowZip64=True) as zf:
        for name, value in arrays.items():
            a = np.asanyarray(value() if callable(value) else value)     # a callable: read when written
            info = zipfile.ZipInfo(name + ".npy", date_time=stamp)
            if compress and _deflates(a):
                info.compress_type = zipfile.ZIP_DEFLATED
                info._compresslevel = DEFLATE_LEVEL        # what ZipFile.open(info, "w") passes to zlib
            else:
                info.compress_type = zipfile.ZIP_STORED
            with zf.open(info, "w", force_zip64=True) as out:
                if a.flags.c_contiguous and a.dtype.kind in "biuf" and a.size:
                    # what write_array writes (header, then the bytes), without its full-size copy
                    np.lib.format.write_array_header_1_0(out, np.lib.format.header_data_from_array_1_0(a))
                    data = memoryview(a.reshape(-1)).cast("B")
                    for i in range(0, len(data), 1 << 22):
                        out.write(data[i:i + (1 << 22)])
                else:
                    np.lib.format.write_array(out, a, allow_pickle=False)


def save(r, path: str | os.PathLike, compress: bool = True) -> Path:
    """Write ``r``'s state to ``path`` atomically; returns the path. ``compress``: zip-deflate
    the arrays that compress (:func:`write_npz`; at 512x384, 1 pass of smallppm: 77 MB plain,
    47.8 MB in 2.2 s deflating every array, 57 MB in ~0.1 s deflating only those that compress).
    The run loop writes its periodic checkpoints plain and the final one compressed."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    meta = {"scene": str(Path(r.scene.path).resolve()), "options": asdict(r.options), "elapsed": r.elapsed,
            "version": __version__, "devices": [d.device.name.strip() for d in r.devices],
            "files": file_hashes([Path(r.scene.path).resolve(), *r.scene.files])}
    if r.cluster_info() is not None:         # the blocks merged into these sums (ppm_cl.cluster)
        meta["cluster"] = r.cluster_info()
    try:
        with open(tmp, "wb") as f:
            sensors = r.sensors                        # the sensors' own state, prefixed (ppm_cl/sensors.py)
            extra = {f"{SENSOR_PREFIX}{k}": v for k, v in sensors.arrays().items()} if sensors is not None else {}
            if getattr(r, "guided", None) is not None:     # guided emission's learnt selection (ppm_cl/guided.py)
                extra.update({f"{GUIDED_PREFIX}{k}": v for k, v in r.guided.arrays().items()})
            prog = r.progressive                     # the float64 sums and, apart, the device's partial ones
            extra.update({f"{PENDING_PREFIX}{k}": v for k, v in prog.pending_arrays(lazy=True).items()})
            write_npz(f, {"__meta__": np.array(json.dumps(meta, default=list)), **prog.committed.arrays(), **extra},
                      compress)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def file_hashes(files) -> dict[str, str]:
    """SHA-256 of each file a scene was read from (the scene file, its meshes, its luminaires)."""
    out = {}
    for f in files:
        h = hashlib.sha256()
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        out[str(f)] = h.hexdigest()
    return out


def changed_files(recorded: dict[str, str]) -> list[str]:
    """The recorded files that are gone or whose content differs now."""
    out = []
    for f, digest in recorded.items():
        try:
            now = file_hashes([f])[f]
        except OSError:
            out.append(f"{f} (gone)")
            continue
        if now != digest:
            out.append(f"{f} (changed)")
    return out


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
        meta["sensor_state"] = {k[len(SENSOR_PREFIX):]: v for k, v in arrays.items() if k.startswith(SENSOR_PREFIX)}
        meta["guided_state"] = {k[len(GUIDED_PREFIX):]: v for k, v in arrays.items() if k.startswith(GUIDED_PREFIX)}
        meta["pending_sums"] = {k[len(PENDING_PREFIX):]: v for k, v in arrays.items() if k.startswith(PENDING_PREFIX)}
        if meta["pending_sums"]:
            from .device_sums import FIELDS, add_into
            want = {"passes", "unit", *FIELDS}
            if set(meta["pending_sums"]) != want:
                raise ValueError(f"partial sums {sorted(meta['pending_sums'])}: expected {sorted(want)}")
            # every reader gets the sums so far; load resumes from the parts
            meta["committed_state"] = state
            state = ProgressiveState.from_arrays(state.arrays())
            add_into(state, meta["pending_sums"], float(meta["pending_sums"]["unit"]))
        meta["options"], meta["elapsed"], meta["scene"] = dict(meta["options"]), float(meta["elapsed"]), meta["scene"]
    except KeyError as err:
        what = str(err.args[0]).split(" is not a file in the archive")[0]
        raise CheckpointError(f"checkpoint {path}: not a ppm-cl checkpoint (no {what!r})") from None
    except (OSError, EOFError, ValueError, TypeError, zipfile.BadZipFile, zlib.error) as err:
        raise CheckpointError(f"checkpoint {path}: cannot be read ({type(err).__name__}: {err})") from None
    return meta, state


def load(path: str | os.PathLike, device=None, allow_changed_scene: bool = False, **options):
    """A :class:`~ppm_cl.render.Renderer` that continues the checkpointed render. ``options``
    may change only what ends the render or what it writes (see the module docstring). A scene
    file, mesh or luminaire whose content changed since the checkpoint is refused unless
    ``allow_changed_scene`` (the statistics would mix two scenes)."""
    from .render import Renderer
    from .scene.format import SceneError
    from .limits import ResourceError
    meta, state = read(path)
    recorded = canonical_names({k: v for k, v in meta["options"].items() if v is not None}, f"checkpoint {path}")
    bad = resume_conflicts(recorded, options)
    if bad:
        raise CheckpointError(f"--resume {path}: these options shaped the estimate and cannot change on resume: "
                              + "; ".join(bad) + " (leave them out, or start a new render)")
    changed = changed_files(meta.get("files", {}))
    if changed and not allow_changed_scene:
        raise CheckpointError(f"--resume {path}: the scene changed since the checkpoint: {', '.join(changed)} "
                              f"(--allow-changed-scene resumes anyway, mixing the old passes with the new scene)")
    values = {k: check_value(k, v, f"checkpoint {path}: option") for k, v in recorded.items()}
    values.update(canonical_names(options, "render option"))
    if device is None and not os.environ.get("PPM_CL_DEVICE") and meta.get("devices"):
        device = ",".join(meta["devices"])      # the same device set: bit-identical continuation
    from .options import RenderOptions
    try:
        if meta.get("pending_sums"):             # continue from the parts, bit for bit
            state = meta["committed_state"]
        r = Renderer(meta["scene"], RenderOptions(**values), device, state=state,
                     sensor_state=meta.get("sensor_state") or None, guided_state=meta.get("guided_state") or None,
                     pending_sums=meta.get("pending_sums") or None)
    except (SceneError, ResourceError):
        raise                                           # they name the scene file / the numbers
    except ValueError as err:
        raise CheckpointError(f"checkpoint {path}: {err}") from None
    r.elapsed = meta["elapsed"]
    return r

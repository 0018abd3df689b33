"""Image output and the JSON-lines run log.

Everything a render writes to disk goes through this module:

* :func:`write_exr` / :func:`read_exr`: one multi-layer OpenEXR file, 32-bit FLOAT channels
  (HALF is too coarse for error layers), written with OpenImageIO. Layers are named arrays:

  =====================  ==============================  ==========================
  layer                  array shape                     EXR channels
  =====================  ==============================  ==========================
  ``"rgb"``              (H, W, 3)                       ``R``, ``G``, ``B``
  any other name ``n``   (H, W, 3)                       ``n.R``, ``n.G``, ``n.B``
  any other name ``n``   (H, W) (or (H, W, 1))           ``n``
  =====================  ==============================  ==========================

  OpenEXR stores channels sorted by name, so :func:`read_exr` never relies on channel
  positions: it looks channels up by name and regroups them into the same layers.

  Metadata (a JSON-able dict) goes into the EXR header as string attributes named
  ``ppmcl:<key>`` -- plain strings verbatim, everything else (numbers, lists, nested dicts)
  JSON-encoded, with the list of JSON-encoded keys in ``ppmcl:_json`` so that reading gives
  back exactly the values written -- and into a JSON sidecar next to the image
  (``path.with_suffix('.json')``), which holds the same dict plus a ``channels`` list.

* :func:`write_png`: an 8-bit sRGB preview (exposure, the piecewise sRGB curve, clamp).

* :class:`JsonlLog` / :func:`read_jsonl`: one JSON object per line, flushed after each line.
  JSON has no NaN or infinity, so **non-finite floats are written as ``null``** (and read back
  as ``None``); numpy scalars and arrays are converted to plain numbers and lists.

Every file is written atomically: to a temporary file in the destination folder, then moved
over the destination with :func:`os.replace`, so an interrupted or failed write never destroys
the previous image. Problems are reported as :class:`FilmError`, naming the path.
"""
from __future__ import annotations

from .errors import PpmClError

import json
import math
import os
import secrets
from collections.abc import Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Iterator

import numpy as np

from . import lazy

oiio = lazy.module("OpenImageIO")     # imported at the first image read or write (start-up, ppm_cl/lazy.py)

#: Prefix of the EXR header attributes that carry our metadata.
META_PREFIX = "ppmcl:"
#: Header attribute listing the metadata keys whose values are JSON-encoded.
_JSON_KEYS_ATTR = META_PREFIX + "_json"
#: Channel suffixes of a 3-channel layer, and the name of the layer stored as bare R, G, B.
RGB = ("R", "G", "B")
RGB_LAYER = "rgb"


class FilmError(PpmClError, RuntimeError):
    """An image or log could not be written or read; the message names the path."""

    def __init__(self, path: os.PathLike | str, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


# --------------------------------------------------------------------------------------------
# JSON helpers
# --------------------------------------------------------------------------------------------

def to_jsonable(obj: Any) -> Any:
    """A copy of ``obj`` that :func:`json.dumps` accepts with ``allow_nan=False``.

    NaN and +-Inf become ``None`` (JSON ``null``); numpy scalars become Python numbers, numpy
    arrays and tuples become lists, paths become strings, mapping keys become strings.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, np.bool_):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, Mapping):
        return {str(key): to_jsonable(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(value) for value in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"cannot write a {type(obj).__name__} as JSON: {obj!r}")


def _dumps(obj: Any, **kwargs: Any) -> str:
    return json.dumps(to_jsonable(obj), allow_nan=False, **kwargs)


# --------------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------------

def _check_folder(path: Path) -> None:
    folder = path.parent
    if not folder.is_dir():
        raise FilmError(path, f"folder {folder} does not exist")


@contextmanager
def atomic_target(path: os.PathLike | str) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success move it over ``path``.

    Usage: ``with atomic_target(out) as tmp: write(tmp)``.

    The temporary name keeps the destination's extension, because OpenImageIO picks the file
    format from it. If the body raises, the temporary file is removed and ``path`` is untouched.
    The writer creates the temporary file itself, so it gets the usual umask permissions.
    """
    path = Path(path)
    _check_folder(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _write_text_atomic(path: Path, text: str) -> None:
    with atomic_target(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _oiio_write(path: Path, channels: list[str], pixels: np.ndarray, attributes: dict[str, str | int],
                fmt: Any) -> None:
    """Write ``pixels`` (H, W, C) with the given channel names and string attributes to ``path``."""
    height, width, nchannels = pixels.shape
    spec = oiio.ImageSpec(width, height, nchannels, fmt)
    spec.channelnames = tuple(channels)
    for name, value in attributes.items():
        spec.attribute(name, value)
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise FilmError(path, f"OpenImageIO cannot write this format: {oiio.geterror()}")
    try:
        if not out.open(str(path), spec):
            raise FilmError(path, f"cannot open for writing: {out.geterror()}")
        if not out.write_image(pixels):
            raise FilmError(path, f"write failed: {out.geterror()}")
    finally:
        out.close()


# --------------------------------------------------------------------------------------------
# EXR
# --------------------------------------------------------------------------------------------

def _layer_channels(path: Path, name: str, array: np.ndarray) -> tuple[list[str], np.ndarray]:
    """Channel names and an (H, W, C) float32 view of one layer; validates name and shape."""
    if not isinstance(name, str) or not name:
        raise FilmError(path, f"layer name must be a non-empty string, got {name!r}")
    if "." in name or name in RGB:
        raise FilmError(path, f"layer name {name!r} is reserved (no '.', not R/G/B)")
    data = np.asarray(array, dtype=np.float32)
    if data.ndim == 3 and data.shape[2] == 1:
        data = data[:, :, 0]
    if data.ndim == 2:
        if name == RGB_LAYER:
            raise FilmError(path, f"layer {RGB_LAYER!r} must be (H, W, 3), got {data.shape}")
        return [name], data[:, :, None]
    if data.ndim == 3 and data.shape[2] == 3:
        if name == RGB_LAYER:
            return list(RGB), data
        return [f"{name}.{c}" for c in RGB], data
    raise FilmError(path, f"layer {name!r} must be (H, W) or (H, W, 3), got shape {data.shape}")


def _header_attributes(metadata: Mapping[str, Any]) -> dict[str, str]:
    attributes: dict[str, str] = {}
    json_keys: list[str] = []
    for key, value in metadata.items():
        key = str(key)
        if META_PREFIX + key == _JSON_KEYS_ATTR:
            raise TypeError(f"metadata key {key!r} is reserved")
        if isinstance(value, str):
            attributes[META_PREFIX + key] = value
        else:
            attributes[META_PREFIX + key] = _dumps(value)
            json_keys.append(key)
    attributes[_JSON_KEYS_ATTR] = _dumps(json_keys)
    return attributes


class LayerStack(Mapping):
    """EXR layers held as channel slices of one (H, W, C) float32 array, in the order
    :func:`write_exr` writes them (``"rgb"`` first): it writes that array as it is, where a plain
    mapping of layers is first concatenated into a copy. ``layout``: (name, 1 or 3 channels) pairs;
    assign a layer with ``stack[name] = array`` (cast to float32 as ``np.asarray`` does, straight
    into the stack: no float32 temporary, half the time of ``asarray`` and a copy, 21 -> 10 ms for
    the 13 layers of a 512x384 render)."""

    def __init__(self, height: int, width: int, layout: list[tuple[str, int]]):
        if layout and layout[0][0] != RGB_LAYER and any(n == RGB_LAYER for n, _ in layout):
            raise ValueError(f"LayerStack: {RGB_LAYER!r} must come first")
        self._slices: dict[str, tuple[int, int]] = {}
        c0 = 0
        for name, c in layout:
            self._slices[name] = (c0, int(c))
            c0 += int(c)
        self.pixels = np.empty((int(height), int(width), c0), np.float32)

    def __getitem__(self, name: str) -> np.ndarray:
        c0, c = self._slices[name]
        return self.pixels[:, :, c0] if c == 1 else self.pixels[:, :, c0:c0 + c]

    def __setitem__(self, name: str, value) -> None:
        dst = self[name]
        np.copyto(dst, np.reshape(value, dst.shape), casting="unsafe")     # float64 -> float32 rounds as astype

    def __iter__(self):
        return iter(self._slices)

    def __len__(self) -> int:
        return len(self._slices)


def write_exr(path: os.PathLike | str, layers: Mapping[str, np.ndarray],
              metadata: Mapping[str, Any] | None = None) -> Path:
    """Write ``layers`` to one FLOAT OpenEXR file and ``metadata`` to its header and sidecar.

    ``layers`` maps a layer name to an (H, W) or (H, W, 3) array, all with the same H and W; see
    the module docstring for the channel names (a :class:`LayerStack` is written without a copy). The EXR and the ``.json`` sidecar (the metadata
    plus a ``channels`` list; a ``channels`` key in ``metadata`` is overwritten there) are each
    written atomically. Returns the EXR path.
    """
    path = Path(path)
    metadata = dict(metadata or {})
    if not layers:
        raise FilmError(path, "no layers to write")
    _check_folder(path)

    channels: list[str] = []
    planes: list[np.ndarray] = []
    size: tuple[int, int] | None = None
    first_layer = ""
    # The "rgb" layer goes first so that viewers show it as the image.
    for name in sorted(layers, key=lambda n: n != RGB_LAYER):
        names, data = _layer_channels(path, name, layers[name])
        if size is None:
            size, first_layer = data.shape[:2], name
            if min(size) < 1:
                raise FilmError(path, f"layer {name!r} is empty: shape {data.shape}")
        elif data.shape[:2] != size:
            raise FilmError(path, f"shape mismatch: layer {name!r} is {data.shape[0]}x{data.shape[1]} "
                                  f"but layer {first_layer!r} is {size[0]}x{size[1]} (HxW)")
        channels += names
        planes.append(data)
    if isinstance(layers, LayerStack):     # its array is these planes, in this order: no copy
        pixels = layers.pixels
    else:
        pixels = np.ascontiguousarray(np.concatenate(planes, axis=2))
    del planes

    try:
        attributes = {"compression": "zip", **_header_attributes(metadata)}
        sidecar = _dumps({**metadata, "channels": channels}, indent=2) + "\n"
    except TypeError as exc:
        raise FilmError(path, f"bad metadata: {exc}") from None

    with atomic_target(path) as tmp:
        _oiio_write(tmp, channels, pixels, attributes, oiio.FLOAT)
    _write_text_atomic(sidecar_path(path), sidecar)
    return path


def sidecar_path(path: os.PathLike | str) -> Path:
    """The JSON sidecar that :func:`write_exr` writes next to ``path``."""
    return Path(path).with_suffix(".json")


def _group_channels(path: Path, channels: list[str]) -> dict[str, list[int] | int]:
    """Map layer name -> channel index (1-channel) or [iR, iG, iB] (3-channel), by name."""
    index = {name: i for i, name in enumerate(channels)}
    groups: dict[str, list[int] | int] = {}
    for name in channels:
        prefix, dot, suffix = name.rpartition(".")
        if name in RGB:
            layer, members = RGB_LAYER, list(RGB)
        elif dot and prefix and suffix in RGB:
            layer, members = prefix, [f"{prefix}.{c}" for c in RGB]
        else:
            groups[name] = index[name]
            continue
        if layer in groups:
            continue
        missing = [m for m in members if m not in index]
        if missing:
            raise FilmError(path, f"layer {layer!r} is missing channel(s) {', '.join(missing)} "
                                  f"(file has {', '.join(channels)})")
        groups[layer] = [index[m] for m in members]
    return groups


def _header_metadata(spec: Any) -> dict[str, Any]:
    raw = {a.name[len(META_PREFIX):]: a.value for a in spec.extra_attribs
           if a.name.startswith(META_PREFIX) and a.name != _JSON_KEYS_ATTR}
    json_keys = set(json.loads(spec.getattribute(_JSON_KEYS_ATTR) or "[]"))
    return {key: json.loads(value) if key in json_keys and isinstance(value, str) else value
            for key, value in raw.items()}


def read_exr(path: os.PathLike | str, required: list[str] | tuple[str, ...] = ()
             ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read an EXR written by :func:`write_exr` (or any EXR) back into layers and metadata.

    Channels are found by name, whatever their order in the file, and regrouped: ``R, G, B``
    into ``"rgb"`` (H, W, 3), ``n.R, n.G, n.B`` into ``n`` (H, W, 3), any other channel into
    an (H, W) layer. ``required`` names layers that must be present. Metadata comes from the
    ``ppmcl:`` header attributes (the sidecar is not needed).
    """
    path = Path(path)
    if not path.is_file():
        raise FilmError(path, "file does not exist")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise FilmError(path, f"cannot open as an image: {oiio.geterror()}")
    try:
        spec = inp.spec()
        channels = list(spec.channelnames)
        pixels = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
        if pixels is None:
            raise FilmError(path, f"cannot read pixels: {inp.geterror()}")
        metadata = _header_metadata(spec)
    finally:
        inp.close()
    pixels = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)

    layers: dict[str, np.ndarray] = {}
    for layer, idx in _group_channels(path, channels).items():
        layers[layer] = np.ascontiguousarray(pixels[:, :, idx])
    missing = [name for name in required if name not in layers]
    if missing:
        raise FilmError(path, f"missing layer(s) {', '.join(missing)} (file has channels "
                              f"{', '.join(channels)})")
    return layers, metadata


# --------------------------------------------------------------------------------------------
# PNG preview
# --------------------------------------------------------------------------------------------

def srgb_encode(x: np.ndarray | float) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1), linear -> encoded, without clamping.

    ``12.92 x`` for ``x <= 0.0031308``, else ``1.055 x^(1/2.4) - 0.055``.
    """
    x = np.asarray(x, dtype=np.float64)
    high = np.maximum(x, 0.0031308, out=np.empty_like(x))      # 1.055 max(x, c)^(1/2.4) - 0.055, in place
    np.power(high, 1.0 / 2.4, out=high)
    high *= 1.055
    high -= 0.055
    np.copyto(high, np.multiply(x, 12.92), where=x <= 0.0031308)
    return high


#: Rows of the image that :func:`write_png` converts at a time.
PNG_ROWS = 64
#: zlib level of the PNG preview (libpng's default is 6): :func:`write_png` of a 512x384 smallppm
#: render takes 40 ms instead of 58 ms (CPU) and the file is 0.2 % larger (428.3 against 427.6 kB;
#: the noisy pixels barely deflate at any level); the pixels are the same.
PNG_LEVEL = 1


def write_png(path: os.PathLike | str, rgb: np.ndarray, exposure: float = 0.0) -> Path:
    """Write an 8-bit sRGB preview of a linear (H, W, 3) or (H, W) image, atomically.

    Pixels are multiplied by ``2**exposure``, sRGB-encoded, clamped to [0, 1] and rounded to
    8 bits; NaN becomes black.
    """
    path = Path(path)
    rgb = np.asarray(rgb)
    if rgb.ndim == 3 and rgb.shape[2] == 1:
        rgb = rgb[:, :, 0]
    if rgb.ndim == 2:
        rgb = rgb[:, :, None]
    if rgb.ndim != 3 or rgb.shape[2] not in (1, 3) or min(rgb.shape[:2]) < 1:
        raise FilmError(path, f"preview needs an (H, W, 3) or (H, W) image, got shape {np.shape(rgb)}")
    pixels = np.empty((*rgb.shape[:2], 3), np.uint8)
    for y in range(0, rgb.shape[0], PNG_ROWS):              # in strips of rows: no full-size float64 copies
        data = np.array(rgb[y:y + PNG_ROWS], dtype=np.float64)
        if data.shape[2] == 1:
            data = np.repeat(data, 3, axis=2)
        data *= 2.0 ** exposure
        encoded = srgb_encode(np.nan_to_num(data, copy=False, nan=0.0, posinf=1.0, neginf=0.0))
        np.clip(encoded, 0.0, 1.0, out=encoded)
        encoded *= 255.0
        pixels[y:y + PNG_ROWS] = np.round(encoded, out=encoded)
    with atomic_target(path) as tmp:
        _oiio_write(tmp, list(RGB), pixels, {"png:compressionLevel": PNG_LEVEL}, oiio.UINT8)
    return path


# --------------------------------------------------------------------------------------------
# JSON-lines log
# --------------------------------------------------------------------------------------------

class JsonlLog:
    """A JSON-lines log: :meth:`write` appends one object per line and flushes it.

    ``append=False`` starts a new log (truncating an existing file); ``append=True`` continues
    an existing one (``--resume``). If the previous run died mid-line, that incomplete last
    line is dropped first so the log stays valid. ``fsync=True`` also forces each line to disk.
    NaN and infinities are written as ``null``. Usable as a context manager.
    """

    def __init__(self, path: os.PathLike | str, append: bool = False, fsync: bool = False):
        self.path = Path(path)
        self.fsync = fsync
        _check_folder(self.path)
        if append and self.path.is_file():
            _drop_partial_line(self.path)
        try:
            self._file: IO[str] | None = open(self.path, "a" if append else "w", encoding="utf-8")
        except OSError as exc:
            raise FilmError(self.path, f"cannot open log: {exc.strerror}") from None

    def write(self, record: Mapping[str, Any]) -> None:
        """Append ``record`` as one line (NaN/Inf -> null) and flush it."""
        if self._file is None:
            raise FilmError(self.path, "log is closed")
        try:
            line = _dumps(record, separators=(",", ":"))
        except TypeError as exc:
            raise FilmError(self.path, f"log record is not JSON-able: {exc}") from None
        self._file.write(line + "\n")
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    @property
    def closed(self) -> bool:
        return self._file is None

    def __enter__(self) -> "JsonlLog":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _drop_partial_line(path: Path) -> None:
    """Truncate ``path`` after its last newline (removes a half-written final line)."""
    with open(path, "rb+") as f:
        data = f.read()
        if data and not data.endswith(b"\n"):
            f.truncate(data.rfind(b"\n") + 1)


def read_jsonl(path: os.PathLike | str) -> list[dict[str, Any]]:
    """All objects of a JSON-lines file, in order (``null`` stays ``None``).

    Blank lines are skipped, and so is an unparsable final line without a newline (a write
    interrupted by a crash); any other malformed line raises :class:`FilmError` with its number.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FilmError(path, "log file does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FilmError(path, f"cannot read log: {exc}") from None
    lines = text.split("\n")
    records: list[dict[str, Any]] = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            if number == len(lines):  # last line, no trailing newline: interrupted write
                break
            raise FilmError(path, f"line {number} is not valid JSON: {exc.msg}") from None
        if not isinstance(record, dict):
            raise FilmError(path, f"line {number} is not a JSON object")
        records.append(record)
    return records

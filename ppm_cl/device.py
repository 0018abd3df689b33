"""OpenCL platform and device choice, program builds from ``cl/``, kernel launches.

Everything that touches ``pyopencl.Platform``/``Device``/``Program`` lives here:

* :func:`list_devices` enumerates every platform and device (``ppm-cl devices``);
* :func:`select_devices` turns a user string into devices (``--device``, ``PPM_CL_DEVICE``);
* :class:`Device` holds one context and queue, builds programs once per context with the
  build options in one place (:data:`BUILD_OPTIONS`, the shared constants of
  :func:`ppm_cl.constants.defines` and the struct declarations of :mod:`ppm_cl.layouts`) and
  launches kernels with an explicit local size and a padded global size (PoCL recompiles for
  every new local size);
* :class:`ProgramCache` keeps the built programs' binaries across runs (``~/.cache/ppm-cl/kernels``,
  ``PPM_CL_CACHE_DIR``; ``PPM_CL_NO_CACHE=1`` turns it off), keyed on everything that shapes a
  binary: the source with every file it includes, the build options and the device, driver and
  platform (PoCL, LLVM) versions. A hit skips the compiler (PoCL's own cache still runs its
  preprocessor and hashes the result: 30-40 ms a program here, against 4 ms from a binary).

The default device is PoCL's CPU device, chosen explicitly by platform name, because two PoCL
platforms (a system one and the one from ``pocl-binary-distribution``) can be visible at once.
"""
from __future__ import annotations

from .errors import PpmClError

import hashlib
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyopencl as cl

from . import constants, layouts

#: Options every program is built with. float32 only: no fp64 in kernels. Denormals may be
#: flushed to zero: nothing this renderer computes lives below float32's 1.2e-38, and on PoCL's CPU
#: device a denormal operand costs a microcode assist each time (a shadow-ray kernel whose float3
#: arithmetic carried a -2 in its unused fourth lane ran 13x slower, 75 against 6 ms: cl/trace.cl,
#: direct_point); the photon trace's time was the same with and without (86 / 84 ms, 886 / 894 ms
#: per pass at 100k / 1M photons, 512x384, ``bench_pass.py --baseline``).
BUILD_OPTIONS = ["-cl-std=CL1.2", "-cl-denorms-are-zero"]

#: Default work-group size. Every launch passes it explicitly and pads the global size.
LOCAL_SIZE = 64


log = logging.getLogger(__name__)


class DeviceError(PpmClError, RuntimeError):
    """A device could not be found, or a program could not be built."""


def cl_dir() -> Path:
    """The folder holding the OpenCL sources: inside the wheel, or ``cl/`` of a source tree."""
    here = Path(__file__).resolve().parent
    for cand in (here / "cl", here.parent / "cl"):
        if (cand / "types.h").is_file():
            return cand
    raise DeviceError(f"OpenCL sources not found next to {here} (looked for cl/types.h)")


def _pyopencl_include() -> Path:
    return Path(cl.__file__).resolve().parent / "cl"


def _source_path(source: str | os.PathLike) -> Path:
    """A program's source file: a bare name is in ``cl/``, anything else a path."""
    if isinstance(source, str) and "/" not in source and os.sep not in source:
        return cl_dir() / source
    return Path(source).resolve()


def _build_defines(defines: dict | None) -> dict:
    """:func:`ppm_cl.constants.defines` plus a program's own ``defines``, which may add, not change."""
    out = constants.defines()
    for k, v in (defines or {}).items():
        if k in out and str(v) != out[k]:
            raise ValueError(f"build define {k}={v}: {k} is ppm_cl.constants' ({out[k]}) and cannot be changed")
        out[k] = v
    return out


def _is_pocl(platform: cl.Platform) -> bool:
    return "portable computing language" in platform.name.lower() or "pocl" in platform.version.lower()


def pocl_version(platform: cl.Platform) -> str | None:
    m = re.search(r"PoCL\s+([0-9][^\s]*)", platform.version)
    return m.group(1) if m else None


def list_devices() -> list[tuple[int, int, cl.Platform, cl.Device]]:
    """Every (platform index, device index, platform, device) visible to the ICD loader."""
    out = []
    try:
        platforms = cl.get_platforms()
    except cl.LogicError:  # no platform at all
        return out
    for pi, p in enumerate(platforms):
        try:
            devs = p.get_devices()
        except cl.Error:
            devs = []
        for di, d in enumerate(devs):
            out.append((pi, di, p, d))
    return out


def describe(platform: cl.Platform, device: cl.Device) -> dict:
    """The facts about a device that every output records."""
    return {
        "platform": platform.name.strip(),
        "platform_version": platform.version.strip(),
        "pocl_version": pocl_version(platform) if _is_pocl(platform) else None,
        "device": device.name.strip(),
        "device_version": device.version.strip(),
        "device_type": cl.device_type.to_string(device.type),
        "compute_units": int(device.max_compute_units),
        "global_mem_bytes": int(device.global_mem_size),
        "max_alloc_bytes": int(device.max_mem_alloc_size),
    }


def select_devices(spec: str | None = None) -> list[tuple[cl.Platform, cl.Device]]:
    """Choose devices from a string.

    ``None`` reads ``PPM_CL_DEVICE``; empty means the default, PoCL's first CPU device.
    ``pocl`` is that default too. ``P:D`` picks platform P, device D (indices from
    ``ppm-cl devices``). ``all`` is every device. A comma-separated list combines specs.
    Anything else is a case-insensitive substring of the platform or device name.
    """
    if spec is None:
        spec = os.environ.get("PPM_CL_DEVICE", "")
    spec = spec.strip()
    devs = list_devices()
    if not devs:
        raise DeviceError("no OpenCL platform found: install pocl-binary-distribution "
                          "(pip install pocl-binary-distribution) or a vendor OpenCL driver")
    if spec.lower() == "all":
        return [(p, d) for _, _, p, d in devs]
    chosen = []
    for part in [s.strip() for s in spec.split(",")] if spec else [""]:
        chosen.append(_select_one(part, devs))
    return chosen


def _select_one(part: str, devs) -> tuple[cl.Platform, cl.Device]:
    if part in ("", "pocl"):
        for _, _, p, d in devs:
            if _is_pocl(p) and d.type & cl.device_type.CPU:
                return p, d
        if part == "pocl":
            raise DeviceError("no PoCL CPU device found; `ppm-cl devices` lists what there is")
        return devs[0][2], devs[0][3]
    m = re.fullmatch(r"(\d+):(\d+)", part)
    if m:
        pi, di = int(m.group(1)), int(m.group(2))
        for a, b, p, d in devs:
            if a == pi and b == di:
                return p, d
        raise DeviceError(f"device {part!r}: no platform {pi} device {di}; "
                          f"`ppm-cl devices` lists {[f'{a}:{b}' for a, b, _, _ in devs]}")
    low = part.lower()
    for _, _, p, d in devs:
        if low in d.name.lower() or low in p.name.lower():
            return p, d
    raise DeviceError(f"device {part!r} matches no platform or device name; "
                      f"`ppm-cl devices` lists {[d.name for _, _, _, d in devs]}")


# --- the program binary cache ------------------------------------------------------------------
#: Bumped when the entry format or the key's recipe changes: old entries are then never read.
CACHE_FORMAT = 1
_MAGIC = b"ppm-cl program binary\n"
_INCLUDE = re.compile(r'^\s*#\s*include\s*[<"]([^>"]+)[>"]', re.M)


def cache_dir() -> Path | None:
    """Where program binaries are kept: ``$PPM_CL_CACHE_DIR``, else ``$XDG_CACHE_HOME/ppm-cl/kernels``
    (``~/.cache/ppm-cl/kernels``); None when ``PPM_CL_NO_CACHE`` is set to anything but 0/empty."""
    if os.environ.get("PPM_CL_NO_CACHE", "").strip() not in ("", "0"):
        return None
    if os.environ.get("PPM_CL_CACHE_DIR"):
        return Path(os.environ["PPM_CL_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ppm-cl" / "kernels"


def device_identity(platform: cl.Platform, device: cl.Device) -> dict:
    """What tells one device's binaries from another's: the platform (name, vendor, version, which
    for PoCL names its own and LLVM's versions), the device (name, vendor, vendor id, type, OpenCL
    and driver versions, compute units) and pyopencl's version (it adds build options). A binary
    is never loaded on a device whose identity differs in any of them."""
    return {"platform": platform.name.strip(), "platform_vendor": platform.vendor.strip(),
            "platform_version": platform.version.strip(), "device": device.name.strip(),
            "vendor": device.vendor.strip(), "vendor_id": int(device.vendor_id), "type": int(device.type),
            "version": device.version.strip(), "driver": device.driver_version.strip(),
            "compute_units": int(device.max_compute_units), "pyopencl": cl.VERSION_TEXT}


def source_closure(src: str, include_dirs: list[Path]) -> list[tuple[str, str]]:
    """(include name, file content) of every file ``src`` includes, recursively, in the order
    found, each once; a name found in no include folder (a system header, or one behind an
    ``#if`` that is never on) is recorded as missing. Every ``#include`` line counts, active or
    not, so the list covers at least what the compiler reads."""
    out, seen, todo = [], set(), [(src, None)]
    while todo:
        text, here = todo.pop(0)
        for name in _INCLUDE.findall(text):
            dirs = ([here] if here is not None else []) + list(include_dirs)
            found = next((d / name for d in dirs if (d / name).is_file()), None)
            key = str(found.resolve()) if found is not None else f"<missing>{name}"
            if key in seen:
                continue
            seen.add(key)
            body = found.read_text() if found is not None else ""
            out.append((name, body))
            if found is not None:
                todo.append((body, found.parent))
    return out


def cache_key(src: str, options: list[str], identity: dict, include_dirs: list[Path]) -> str:
    """SHA-256 over everything that shapes a program binary: :data:`CACHE_FORMAT`, the source and
    the content of every file it includes (:func:`source_closure`), the build options (with the
    ``PYOPENCL_BUILD_OPTIONS`` pyopencl appends), every ``POCL_*`` setting of the environment
    (they may change how PoCL compiles) and the :func:`device_identity`."""
    h = hashlib.sha256()

    def put(tag: str, value: str):
        b = value.encode()
        h.update(f"{tag}:{len(b)}:".encode() + b)
    put("format", str(CACHE_FORMAT))
    put("source", src)
    for name, body in source_closure(src, include_dirs):
        put("include", name)
        put("body", body)
    for o in options:
        put("option", o)
    put("pyopencl_options", os.environ.get("PYOPENCL_BUILD_OPTIONS", ""))
    for k in sorted(k for k in os.environ if k.startswith("POCL_")):
        put("env", f"{k}={os.environ[k]}")
    for k, v in sorted(identity.items()):
        put("device", f"{k}={v}")
    return h.hexdigest()


class ProgramCache:
    """Program binaries on disk, one file per :func:`cache_key`: ``<dir>/<key[:2]>/<key>.bin``
    holding a magic line, the SHA-256 of the binary and the binary. :meth:`load` returns None for
    a missing entry and for one that is unreadable, truncated or fails its checksum (counted in
    ``stats["corrupt"]``); the caller then builds from source and stores the result (:meth:`store`)
    (atomically: a temporary file renamed into place, so readers never see half an entry). A
    binary that the driver refuses although its checksum holds (``Device`` counts it as
    ``stale``) is rebuilt and replaced the same way. Failing to write (a read-only or full disk)
    only loses the saving: it is logged, never raised."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.stats = {"hit": 0, "miss": 0, "corrupt": 0, "stale": 0, "stored": 0, "write_failed": 0}

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.bin"

    def load(self, key: str) -> bytes | None:
        p = self.path(key)
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            self.stats["miss"] += 1
            return None
        except OSError as err:
            log.debug("program cache: cannot read %s (%s)", p, err)
            self.stats["miss"] += 1
            return None
        n = len(_MAGIC)
        body = data[n + 32:]
        if data[:n] != _MAGIC or len(data) <= n + 32 or hashlib.sha256(body).digest() != data[n:n + 32]:
            log.debug("program cache: %s is corrupt; rebuilding", p)
            self.stats["corrupt"] += 1
            return None
        self.stats["hit"] += 1
        return body

    def store(self, key: str, binary: bytes) -> None:
        p = self.path(key)
        tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_bytes(_MAGIC + hashlib.sha256(binary).digest() + binary)
            os.replace(tmp, p)
            self.stats["stored"] += 1
        except OSError as err:
            log.debug("program cache: cannot write %s (%s)", p, err)
            self.stats["write_failed"] += 1
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass


@dataclass
class Device:
    """One OpenCL device with its context, queue and program cache."""

    platform: cl.Platform
    device: cl.Device
    ctx: cl.Context = field(init=False)
    queue: cl.CommandQueue = field(init=False)
    _programs: dict = field(init=False, default_factory=dict)
    _layout_header: str | None = field(init=False, default=None)
    #: The on-disk binary cache (:class:`ProgramCache`; None: :func:`cache_dir` is off), and beside
    #: it the struct declarations that :func:`ppm_cl.layouts.c_declarations` checked on this device.
    binary_cache: ProgramCache | None = field(init=False, default=None)
    layout_cache: ProgramCache | None = field(init=False, default=None)

    def __post_init__(self):
        self.ctx = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.ctx)
        root = cache_dir()
        self.binary_cache = ProgramCache(root) if root is not None else None
        self.layout_cache = ProgramCache(root / "layouts") if root is not None else None
        self._identity = None

    @property
    def identity(self) -> dict:
        """:func:`device_identity` (made once)."""
        if self._identity is None:
            self._identity = device_identity(self.platform, self.device)
        return self._identity

    @property
    def info(self) -> dict:
        return describe(self.platform, self.device)

    @property
    def local_size(self) -> int:
        return min(LOCAL_SIZE, int(self.device.max_work_group_size))

    @property
    def layout_header(self) -> str:
        """The C declarations of :mod:`ppm_cl.layouts`' structs for this device (made once), which
        every program's source starts with."""
        if self._layout_header is None:
            self._layout_header = ("/* generated by ppm_cl.layouts */\n#define PPM_LAYOUTS 1\n"
                                   + layouts.c_declarations(self.device, self.layout_cache, self.identity))
        return self._layout_header

    def program(self, source: str | os.PathLike, defines: dict | None = None) -> cl.Program:
        """Build a program once per (source, defines) for this context.

        ``source`` is a file name in ``cl/`` (:func:`cl_dir`), or a path to a file anywhere (a
        ``Path``, or a string with a ``/``: test kernels), which sees the includes of its own
        folder and of ``cl/``. Every build gets :func:`ppm_cl.constants.defines` (``defines``
        may not change them) and starts with :attr:`layout_header`; a ``#line`` marker makes
        build errors name the real file and line."""
        path = _source_path(source)
        key = (str(path), tuple(sorted((defines or {}).items())))
        prog = self._programs.get(key)
        if prog is None:
            text = path.read_text()
            src_dir = cl_dir()
            src = self.layout_header + f'#line 1 "{path.name}"\n' + text
            opts = list(BUILD_OPTIONS) + [f"-I{path.parent}"] * (path.parent != src_dir)
            opts += [f"-I{src_dir}", f"-I{_pyopencl_include()}"]
            for k, v in sorted(_build_defines(defines).items()):
                opts.append(f"-D{k}={v}")
            prog = self._build(path, src, opts, [path.parent, src_dir, _pyopencl_include()])
            self._programs[key] = prog
        return prog

    def _build(self, path: Path, src: str, opts: list[str], include_dirs: list[Path]) -> cl.Program:
        """The program from the binary cache, else built from source (and then stored there)."""
        cache, ckey = self.binary_cache, None
        if cache is not None:
            ckey = cache_key(src, opts, self.identity, include_dirs)
            binary = cache.load(ckey)
            if binary is not None:
                try:
                    return cl.Program(self.ctx, [self.device], [binary]).build(options=opts)
                except (cl.Error, ValueError) as err:    # refused by the driver: rebuild from source
                    log.debug("program cache: the driver refused %s (%s); rebuilding", cache.path(ckey), err)
                    cache.stats["stale"] += 1
        try:
            prog = cl.Program(self.ctx, src).build(options=opts)
        except cl.RuntimeError as err:  # the build log names the file and line
            raise DeviceError(f"OpenCL build of {path} failed on {self.device.name.strip()}:\n{err}") from None
        if cache is not None:
            binaries = prog.binaries
            if len(binaries) == 1 and binaries[0]:
                cache.store(ckey, bytes(binaries[0]))
        return prog

    def kernel(self, source: str | os.PathLike, name: str, defines: dict | None = None) -> cl.Kernel:
        """Kernel ``name`` of :meth:`program` (``source``, ``defines``), cached."""
        cache_key = ("kernel", str(_source_path(source)), name, tuple(sorted((defines or {}).items())))
        k = self._programs.get(cache_key)
        if k is None:
            k = getattr(self.program(source, defines), name)
            self._programs[cache_key] = k
        return k

    def launch(self, kernel: cl.Kernel, n: int, *args, local: int | None = None):
        """Run ``kernel`` over ``n`` items; the kernel's first argument is ``n`` (it pads)."""
        ls = local or self.local_size
        gs = max(ls, -(-int(n) // ls) * ls)
        return kernel(self.queue, (gs,), (ls,), np.int32(n), *args)

    # buffers -------------------------------------------------------------------------
    def to_device(self, array: np.ndarray) -> cl.Buffer:
        a = np.ascontiguousarray(array)
        if a.nbytes == 0:
            a = np.zeros(4, np.uint8)
        return cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=a)

    def empty(self, nbytes: int) -> cl.Buffer:
        return cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, size=max(int(nbytes), 4))

    def read(self, buf: cl.Buffer, shape, dtype) -> np.ndarray:
        out = np.empty(shape, dtype)
        cl.enqueue_copy(self.queue, out, buf)
        return out


def open_device(spec: str | None = None) -> Device:
    """The first device that ``spec`` selects, opened."""
    p, d = select_devices(spec)[0]
    return Device(p, d)


def open_devices(spec: str | None = None) -> list[Device]:
    return [Device(p, d) for p, d in select_devices(spec)]

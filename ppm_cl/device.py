"""OpenCL platform and device choice, program builds from ``cl/``, kernel launches.

Everything that touches ``pyopencl.Platform``/``Device``/``Program`` lives here:

* :func:`list_devices` enumerates every platform and device (``ppm-cl devices``);
* :func:`select_devices` turns a user string into devices (``--device``, ``PPM_CL_DEVICE``);
* :class:`Device` holds one context and queue, builds programs once per context with the
  build options in one place (:data:`BUILD_OPTIONS`, the shared constants of
  :func:`ppm_cl.constants.defines` and the struct declarations of :mod:`ppm_cl.layouts`) and
  launches kernels with an explicit local size and a padded global size (PoCL recompiles for
  every new local size).

The default device is PoCL's CPU device, chosen explicitly by platform name, because two PoCL
platforms (a system one and the one from ``pocl-binary-distribution``) can be visible at once.
"""
from __future__ import annotations

from .errors import PpmClError

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyopencl as cl

from . import constants, layouts

#: Options every program is built with. float32 only: no fp64 in kernels.
BUILD_OPTIONS = ["-cl-std=CL1.2"]

#: Default work-group size. Every launch passes it explicitly and pads the global size.
LOCAL_SIZE = 64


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


@dataclass
class Device:
    """One OpenCL device with its context, queue and program cache."""

    platform: cl.Platform
    device: cl.Device
    ctx: cl.Context = field(init=False)
    queue: cl.CommandQueue = field(init=False)
    _programs: dict = field(init=False, default_factory=dict)
    _layout_header: str | None = field(init=False, default=None)

    def __post_init__(self):
        self.ctx = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.ctx)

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
                                   + layouts.c_declarations(self.device))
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
            try:
                prog = cl.Program(self.ctx, src).build(options=opts)
            except cl.RuntimeError as err:  # the build log names the file and line
                raise DeviceError(f"OpenCL build of {path} failed on {self.device.name.strip()}:\n{err}") from None
            self._programs[key] = prog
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

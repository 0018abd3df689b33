"""Device memory needed by a render, checked before anything is allocated.

:func:`check_resources` adds up every buffer that :class:`ppm_cl.passes.PassKernels` (and,
given the scene, :class:`ppm_cl.scene.buffers.DeviceScene`) creates for an image of
``width x height`` pixels and ``photons_per_pass`` photons with ``photon_slots`` slots each, and
raises :class:`ResourceError` -- a ``ValueError``, so the CLI prints it and exits with status 2 --
when one buffer exceeds the device's ``max_mem_alloc_size``, the sum exceeds its
``global_mem_size``, or a count overflows the kernels' 32-bit indices. The message gives the
numbers and the largest photon count that would fit, e.g. (a device-info object with 8 GiB of global
memory and 2 GiB per allocation, ``host_memory=None``)::

    photons_per_pass = 50000000 needs a 8.94 GiB photon buffer (200000128 entries x 48 B), but device
    'fake-gpu' allows at most 2 GiB per allocation (max_mem_alloc_size); total 21.6 GiB
    (23239928984 B) > global memory 8 GiB of device 'fake-gpu' (global_mem_size); at most 11184776
    photons per pass fit at 1920x1080 (--photons-per-pass)

The sizes mirror ``passes.py`` (keep them in step when it changes); E = the photon pool's entries
(``POOL_INITIAL_PER_PATH`` = 4 per path to begin with, never more than a pass can store, plus
``POOL_SPILL`` spill entries), T = ``next_pow2(2 N)`` (at least 1024) the hash-table size:

================================  =====================================================
buffer                            bytes
================================  =====================================================
hitpoints                         4 float4 per pixel (position, normal, weight, direct)
per-pixel radii                   2 float per pixel (R^2, R_lap^2)
gather output                     2 float4 per pixel (flux + count, Laplacian + count)
photon pool                       3 float4 (position, power, direction) + 1 uint key per entry
pool table                        1 uint per path and chunk of POOL_CHUNK photons; the counters
Laplacian grid keys               1 uint per slot of the subset: ceil(N / laplacian_every) x slots
radix sort scratch                2 uint per grid entry (the grid's own planes are the other half)
radiance grid (sorted copy)       10 float planes of E entries, (T + 1) uint cell starts
Laplacian grid (subset)           10 float planes of ceil(E / laplacian_every), (T + 1) uint
================================  =====================================================

A pass that stores more than the pool or a grid holds grows it first (``PassKernels``), so this is
what a render starts with. Host memory (the float64 progressive state and its temporaries) is
estimated in :attr:`Resources.host_bytes` and checked against the machine's physical memory.
"""
from __future__ import annotations

from .errors import PpmClError

import os
from dataclasses import dataclass, field
from typing import Any, Mapping

from .constants import (F4, POOL_CHUNK, POOL_COUNTER_STRIDE, POOL_INITIAL_PER_PATH, POOL_SPILL, POOL_STRIPES, RADIX_CHUNKS,
                        RADIX_MAX_BINS, next_pow2, plane_stride, pool_region, pool_region_max)
from .device_sums import PLANES as DEVICE_SUMS
from .layouts import MATERIAL

U32 = 4
INT32_MAX = 2**31 - 1
LOCAL_PAD = 1024        # launches pad the global size to a multiple of the local size (<= this)
LOCAL_SIZE = 64         # ppm_cl.device.LOCAL_SIZE (the work-group size: the pool's stripes are by work-group)


class ResourceError(PpmClError, ValueError):
    """A render does not fit the device; the message has the numbers."""


def fmt_bytes(n: float) -> str:
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


@dataclass
class Resources:
    """What a render allocates: ``buffers`` maps a buffer's name to (count, bytes each, bytes)."""

    buffers: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    host_bytes: int = 0

    def add(self, name: str, count: int, size: int, copies: int = 1):
        for i in range(copies):
            key = name if copies == 1 else f"{name} {i + 1}"
            self.buffers[key] = (int(count), int(size), max(int(count) * int(size), 4))

    @property
    def total(self) -> int:
        return sum(b for _, _, b in self.buffers.values())

    @property
    def largest(self) -> tuple[str, tuple[int, int, int]]:
        return max(self.buffers.items(), key=lambda kv: kv[1][2])

    def table(self) -> str:
        rows = [f"{k:32s} {c:>12d} x {s:>3d} B = {fmt_bytes(b)}" for k, (c, s, b) in self.buffers.items()]
        return "\n".join(rows + [f"{'total':32s} {fmt_bytes(self.total)}"])


def resources(width: int, height: int, photons_per_pass: int, photon_slots: int,
              laplacian_every: int = 8, scene=None, device_sums: bool = True) -> Resources:
    """The buffers of :class:`~ppm_cl.passes.PassKernels` (and of the scene, if given), with those
    of the image's device sums (:class:`~ppm_cl.device_sums.DeviceSums`) unless ``device_sums``
    is False."""
    P, N = int(width) * int(height), int(photons_per_pass)
    L = max(int(laplacian_every), 1)
    SL = -(-N // L) * int(photon_slots)
    T = next_pow2(2 * N)
    E = POOL_STRIPES * min(pool_region(POOL_INITIAL_PER_PATH * N), pool_region_max(N, photon_slots, LOCAL_SIZE))
    r = Resources()
    r.add("hitpoints (float4)", P, F4, copies=4)
    r.add("edge-ray pixel marks (uchar)", P, 1)
    r.add("per-pixel radius^2 (float)", P, 4, copies=2)
    r.add("gather output (float4)", P, F4, copies=2)
    if device_sums:
        for name, ch, _ in DEVICE_SUMS:
            r.add(f"image sum {name} (float32 partial sum)", P, 4 * ch)
        r.add("image direct term (float4)", P, 16)
        r.add("image sums' non-finite flag (int)", 1, 4)
    r.add("photon pool (3 float4)", E + POOL_SPILL, 3 * F4)
    r.add("photon pool keys (uint)", E + POOL_SPILL, U32)
    r.add("photon pool table (uint)", N * -(-int(photon_slots) // POOL_CHUNK), U32)
    r.add("photon pool counters (uint)", POOL_STRIPES * POOL_COUNTER_STRIDE, U32)
    r.add("Laplacian grid keys (uint)", SL, U32)
    r.add("photon segment counts (uint)", N, U32)
    r.add("radix sort keys and values (uint)", E, U32, copies=2)
    r.add("radix sort histograms (uint)", RADIX_CHUNKS * RADIX_MAX_BINS, U32)
    for name, cap in (("radiance", E), ("Laplacian", -(-E // L))):
        stride = plane_stride(cap)                          # passes.PhotonGrid's plane stride
        r.add(f"{name} grid positions (4 float planes)", stride, 4 * 4)
        r.add(f"{name} grid flux (3 float planes)", stride, 3 * 4)
        r.add(f"{name} grid directions (3 float planes)", stride, 3 * 4)
        r.add(f"{name} grid cell starts (uint)", T + 1, U32)
        r.add(f"{name} grid count (2 uint)", 2, U32)
    if scene is not None:
        _scene_buffers(r, scene)
    r.host_bytes = host_bytes(P)
    return r


#: Host bytes per pixel at the peak of a render: the float64 progressive state (54 doubles, 432 B)
#: and the estimate and outputs at the end (512x384: 176 MiB of numpy at the peak, tracemalloc).
HOST_BYTES_PER_PIXEL = 950


def host_bytes(pixels: int) -> int:
    """Host memory at the peak of a render (:data:`HOST_BYTES_PER_PIXEL` a pixel); the host holds no
    photon data (the grids are built on the device)."""
    return HOST_BYTES_PER_PIXEL * int(pixels)


def _scene_buffers(r: Resources, scene) -> None:
    import numpy as np
    T = int(np.asarray(scene.tri_verts).reshape(-1, 9).shape[0])
    Sp = int(np.asarray(scene.spheres).reshape(-1, 4).shape[0])
    prims = T + Sp
    r.add("scene BVH nodes (2 float4)", max(2 * prims - 1, 1), 2 * F4)   # a binary BVH has <= 2n - 1 nodes
    r.add("scene BVH primitive ids (int)", prims, 4)
    r.add("scene triangles (3 float4)", T, 3 * F4)
    r.add("scene spheres (float4)", Sp, F4)
    r.add("scene shading normals (3 float4)", int(getattr(scene, "n_smooth", 0)), 3 * F4)   # smooth triangles only
    r.add("scene materials (2 float4)", len(scene.materials), MATERIAL.itemsize)   # layouts.MATERIAL
    r.add("scene primitive materials (int)", prims, 4)
    E = sum(len(np.asarray(getattr(light, "triangles", np.zeros((1, 3, 3)))).reshape(-1, 9))
            for light in scene.lights)                                  # area lights: one row per triangle
    r.add("scene emitters (4 float4)", E, 4 * F4)
    r.add("scene emitter cdf (float)", E, 4)
    from .scene.types import LuminaireLight, luminaire_table_size
    L = sum(luminaire_table_size(x.photometry.c_angles.size, x.photometry.gamma_angles.size)
            for x in scene.lights if isinstance(x, LuminaireLight))
    r.add("scene luminaire tables (float)", max(L, 1), 4)            # Scene.luminaire_table


def device_limits(device: Any) -> tuple[str, int, int]:
    """(name, global_mem_size, max_mem_alloc_size) of a :class:`ppm_cl.device.Device`, a
    ``pyopencl.Device``, a dict like :func:`ppm_cl.device.describe`'s, or any object with
    ``name``, ``global_mem_size`` and ``max_mem_alloc_size`` attributes."""
    if isinstance(device, Mapping):
        return str(device["device"]).strip(), int(device["global_mem_bytes"]), int(device["max_alloc_bytes"])
    d = getattr(device, "device", device)             # ppm_cl.device.Device -> pyopencl.Device
    return str(d.name).strip(), int(d.global_mem_size), int(d.max_mem_alloc_size)


def is_cpu(device: Any) -> bool:
    """Whether the device's buffers live in host memory (an OpenCL CPU device such as PoCL's)."""
    d = getattr(device, "device", device)
    try:
        import pyopencl as cl
        return bool(int(d.type) & cl.device_type.CPU)
    except Exception:  # noqa: BLE001  (a fake device-info object, or no pyopencl)
        return False


def physical_memory() -> int | None:
    """This machine's RAM in bytes (None where the OS does not say)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


@dataclass
class _Limits:
    name: str
    global_mem: int          # already times `fraction`
    max_alloc: int
    host_memory: int | None
    cpu: bool                # device buffers count against host memory too


def _problems(lim: _Limits, width: int, height: int, n: int, slots: int, lap_every: int, scene):
    """(list of problems, device short?, host short?, Resources)."""
    P, S = int(width) * int(height), int(n) * int(slots)
    problems, device_short = [], False
    if S + LOCAL_PAD > INT32_MAX:
        problems.append(f"photons_per_pass x photon_slots = {n} x {slots} = {S} photon slots: the kernels "
                        f"index slots with 32-bit ints (at most {INT32_MAX - LOCAL_PAD})")
        device_short = True
    if P + LOCAL_PAD > INT32_MAX:
        problems.append(f"{width}x{height} = {P} pixels: the kernels index pixels with 32-bit ints")
    r = resources(width, height, n, slots, lap_every, scene)
    big_name, (count, size, nbytes) = r.largest
    if nbytes > lim.max_alloc:
        if "photon" in big_name:
            what = f"photons_per_pass = {n} needs a {fmt_bytes(nbytes)} photon buffer ({count} entries x {size} B)"
        elif "scene" in big_name:
            what = f"the scene needs a {fmt_bytes(nbytes)} buffer ({big_name}: {count} x {size} B)"
        else:
            what = f"{width}x{height} pixels need a {fmt_bytes(nbytes)} per-pixel buffer ({count} x {size} B)"
        problems.append(f"{what}, but device {lim.name!r} allows at most {fmt_bytes(lim.max_alloc)} per "
                        f"allocation (max_mem_alloc_size)")
        device_short = True
    if r.total > lim.global_mem:
        problems.append(f"total {fmt_bytes(r.total)} ({r.total} B) > global memory {fmt_bytes(lim.global_mem)} "
                        f"of device {lim.name!r} (global_mem_size)")
        device_short = True
    need = r.host_bytes + (r.total if lim.cpu else 0)
    host_short = bool(lim.host_memory) and need > lim.host_memory
    if host_short:
        parts = (["the device buffers (a CPU device's live in host memory)"] if lim.cpu else []) + [
            f"~{HOST_BYTES_PER_PIXEL} B per pixel ({width}x{height}) for the float64 progressive state, the "
            f"estimate and the outputs"]
        problems.append(f"the host needs about {fmt_bytes(need)} ({' + '.join(parts)}) > host memory "
                        f"{fmt_bytes(lim.host_memory)}")
    return problems, device_short, host_short, r


def _limits(device: Any, fraction: float, host_memory) -> _Limits:
    name, glob, alloc = device_limits(device)
    if host_memory is True:
        host_memory = physical_memory()
    return _Limits(name, int(glob * fraction), alloc, host_memory or None, is_cpu(device))


def _max_photons(lim: _Limits, width, height, slots, lap_every, scene) -> int:
    lo, hi = 0, (INT32_MAX - LOCAL_PAD) // max(int(slots), 1)
    while lo < hi:                                   # bytes grow monotonically with the photon count
        mid = (lo + hi + 1) // 2
        if not _problems(lim, width, height, mid, slots, lap_every, scene)[0]:
            lo = mid
        else:
            hi = mid - 1
    return lo


def max_photons_per_pass(device: Any, width: int, height: int, photon_slots: int, *, laplacian_every: int = 8,
                         scene=None, fraction: float = 1.0, host_memory: int | None | bool = True) -> int:
    """The largest ``photons_per_pass`` that passes :func:`check_resources` (0: none does)."""
    return _max_photons(_limits(device, fraction, host_memory), width, height, photon_slots, laplacian_every, scene)


def check_resources(device: Any, width: int, height: int, photons_per_pass: int, photon_slots: int,
                    *, laplacian_every: int = 8, scene=None, fraction: float = 1.0,
                    host_memory: int | None | bool = True) -> Resources:
    """Raise :class:`ResourceError` if the render's buffers cannot fit ``device``; else return the
    :class:`Resources`.

    ``device``: see :func:`device_limits`. ``scene`` (optional) adds the scene's buffers.
    ``fraction`` < 1 keeps that share of global memory as the limit. ``host_memory``: bytes of host
    RAM to check :attr:`Resources.host_bytes` against (plus the device buffers on a CPU device);
    True (default): this machine's physical memory; None/False: no host check.
    """
    for what, v in (("width", width), ("height", height), ("photons_per_pass", photons_per_pass),
                    ("photon_slots", photon_slots), ("laplacian_every", laplacian_every)):
        if int(v) < 1:
            raise ResourceError(f"{what} = {v}: must be >= 1")
    lim = _limits(device, fraction, host_memory)
    problems, device_short, host_short, r = _problems(lim, width, height, photons_per_pass, photon_slots,
                                                      laplacian_every, scene)
    if problems:
        fit = _max_photons(lim, width, height, photon_slots, laplacian_every, scene)
        hint = (f"at most {fit} photons per pass fit at {width}x{height} (--photons-per-pass)" if fit
                else f"even 1 photon per pass does not fit at {width}x{height}: lower --resolution")
        raise ResourceError("; ".join(problems + [hint]))
    return r


__all__ = ["ResourceError", "Resources", "check_resources", "device_limits", "fmt_bytes", "host_bytes", "is_cpu",
           "max_photons_per_pass", "physical_memory", "resources"]

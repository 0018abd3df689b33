"""Batch ray queries from Python: closest hit (:func:`intersect`) and occlusion (:func:`occluded`).

Both run ``cl/trace.cl`` over the scene's BVH on an OpenCL device; the scene is uploaded once per
(device, scene) and cached (:func:`device_scene`), so repeated calls only move rays. Distances are
parametric along the given directions (the distance itself when they are unit vectors); the
interval searched is the open ``(tmin, tmax)``; normals are the unit geometric normals of
``prim_normal`` (triangle winding or sphere outward), not flipped toward the ray.

``scene`` may be a :class:`~ppm_cl.scene.types.Scene`, a :class:`~ppm_cl.scene.buffers.DeviceScene`
or raw geometry: a (T, 3, 3) triangle array, or a ``(tri_verts, spheres)`` pair (see
:func:`geometry_scene`).
"""
from __future__ import annotations

import os
import weakref
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .device import Device, open_device
from .scene.buffers import DeviceScene
from .scene.types import Camera, Material, Scene

#: Rays per kernel launch; bigger batches are split.
CHUNK = 1 << 22
_SCENE_CACHE_SIZE = 8


@dataclass
class Intersections:
    """Closest hits of a batch of rays; misses have ``t = inf``, ``prim = material = -1``, normal 0."""

    t: np.ndarray          # (n,) float32
    prim: np.ndarray       # (n,) int32, global prim id
    normal: np.ndarray     # (n, 3) float32
    material: np.ndarray   # (n,) int32
    #: with ``shading=True``: (n, 3) float32 shading normal (the interpolated corner normals of a
    #: triangle that has them, on its winding side; else the geometric normal; 0 on a miss)
    shading_normal: np.ndarray | None = None
    smooth: np.ndarray | None = None      # with ``shading=True``: (n,) bool, the hit has shading normals

    @property
    def hit(self) -> np.ndarray:
        return self.prim >= 0

    def __len__(self) -> int:
        return len(self.t)


def geometry_scene(tri_verts=None, spheres=None, name: str = "geometry") -> Scene:
    """A minimal :class:`Scene` around bare geometry: one diffuse material, no lights."""
    tv = np.zeros((0, 3, 3), np.float32) if tri_verts is None else np.asarray(tri_verts, np.float32).reshape(-1, 3, 3)
    sp = np.zeros((0, 4), np.float32) if spheres is None else np.asarray(spheres, np.float32).reshape(-1, 4)
    cam = Camera(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]), 45.0, 64, 64)
    return Scene(path="", camera=cam, materials=[Material("default", "diffuse", np.full(3, 0.5))],
                 tri_verts=tv, tri_mat=np.zeros(len(tv), np.int32), spheres=sp,
                 sphere_mat=np.zeros(len(sp), np.int32), name=name)


# --- device and scene caches ---------------------------------------------------------
_devices: dict[str, Device] = {}
_scenes: "OrderedDict[tuple[int, int], tuple[weakref.ref, weakref.ref, DeviceScene]]" = OrderedDict()


def get_device(device=None) -> Device:
    """``None`` (``PPM_CL_DEVICE`` or the default), a spec string, or a :class:`Device`."""
    if isinstance(device, Device):
        return device
    spec = os.environ.get("PPM_CL_DEVICE", "") if device is None else str(device)
    dev = _devices.get(spec)
    if dev is None:
        dev = _devices[spec] = open_device(spec)
    return dev


def device_scene(scene, device=None) -> DeviceScene:
    """The cached :class:`DeviceScene` of ``scene`` on ``device`` (built on first use).

    The cache holds the scene by identity: changing a scene's arrays in place after the first
    call is not seen; make a new Scene (or call :func:`clear_cache`).
    """
    if isinstance(scene, DeviceScene):
        return scene
    dev = get_device(device)
    key = (id(dev), id(scene))
    entry = _scenes.get(key)
    if entry is not None and entry[0]() is dev and entry[1]() is scene:
        _scenes.move_to_end(key)
        return entry[2]
    ds = DeviceScene(dev, scene)
    _scenes[key] = (weakref.ref(dev), weakref.ref(scene), ds)
    while len(_scenes) > _SCENE_CACHE_SIZE:
        _scenes.popitem(last=False)
    return ds


def clear_cache() -> None:
    _scenes.clear()


_raw_scenes: "OrderedDict[tuple, tuple]" = OrderedDict()


def _geometry(scene) -> Scene:
    """A Scene for bare arrays, the same one while the same array objects are passed."""
    if isinstance(scene, np.ndarray):
        tv, sp = scene, None
    elif isinstance(scene, tuple) and len(scene) == 2:
        tv, sp = scene
    else:
        raise TypeError(f"cannot use {type(scene).__name__} as a scene")
    parts = [x for x in (tv, sp) if x is not None]
    if not all(isinstance(x, np.ndarray) for x in parts):
        return geometry_scene(tv, sp)
    key = (id(tv), id(sp))
    ent = _raw_scenes.get(key)
    if ent is not None and all(r() is x for r, x in zip(ent[0], parts)):
        return ent[1]
    s = geometry_scene(tv, sp)
    _raw_scenes[key] = ([weakref.ref(x) for x in parts], s)
    while len(_raw_scenes) > _SCENE_CACHE_SIZE:
        _raw_scenes.popitem(last=False)
    return s


def _prepare(scene, device) -> DeviceScene:
    if not isinstance(scene, (Scene, DeviceScene)):
        scene = _geometry(scene)
    return device_scene(scene, device)


def _array(name: str, value) -> np.ndarray:
    """``value`` as a float32 array; a TypeError naming the argument for anything not real numbers."""
    try:
        a = np.asarray(value)
    except Exception as e:       # ragged lists and the like
        raise TypeError(f"{name} must be an array of real numbers: {e}") from None
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise TypeError(f"{name} must be an array of real numbers (int or float), not {a.dtype.name} "
                        f"({type(value).__name__})")
    return a.astype(np.float32)


def _points(name: str, value) -> np.ndarray:
    """(N, 3) or (3,) -> (N, 3) / (1, 3); anything else is refused (no silent reshape)."""
    a = _array(name, value)
    if a.shape == (3,):
        return a[None]
    if a.ndim != 2 or a.shape[1] != 3:
        hint = "; it looks like (3, N): pass its transpose (.T)" if a.ndim == 2 and a.shape[0] == 3 else ""
        raise ValueError(f"{name} has shape {a.shape}: it must be (N, 3), one row per ray, or (3,) for "
                         f"one {name[:-1]} shared by every ray{hint}")
    return a


def _interval(name: str, value, n: int) -> np.ndarray:
    a = _array(name, value)
    if a.shape not in ((), (1,), (n,)):
        raise ValueError(f"{name} has shape {a.shape}; it must be a number or one per ray ({n})")
    return np.broadcast_to(a.reshape(-1) if a.ndim else a, (n,))


def _rays(origins, directions, tmin, tmax):
    """The kernels' ray layout: (n, 4) origin + tmin and (n, 4) direction + tmax.

    ``origins`` and ``directions`` are (N, 3) arrays, or one (3,) vector broadcast to the other's N;
    ``tmin`` / ``tmax`` numbers or (N,) arrays. Wrong types raise TypeError, wrong shapes
    ValueError, each naming the argument.
    """
    o = _points("origins", origins)
    d = _points("directions", directions)
    if len(o) != len(d):
        if len(o) != 1 and len(d) != 1:
            raise ValueError(f"origins ({len(o)} rays) and directions ({len(d)} rays) differ in length; "
                             "pass as many of each, or one (3,) origin or direction for all rays")
        n = max(len(o), len(d))
        o, d = np.broadcast_to(o, (n, 3)), np.broadcast_to(d, (n, 3))
    n = len(o)
    org = np.empty((n, 4), np.float32)
    dirs = np.empty((n, 4), np.float32)
    org[:, :3], dirs[:, :3] = o, d
    org[:, 3] = _interval("tmin", tmin, n)
    dirs[:, 3] = _interval("tmax", tmax, n)
    return org, dirs


def _launch(ds: DeviceScene, kernel: str, org, dirs, outs):
    """Run ``kernel`` over the rays in chunks; ``outs``: (host array, bytes per ray) to fill."""
    dev = ds.device
    k = dev.kernel("trace.cl", kernel)
    n = len(org)
    for a in range(0, n, CHUNK):
        b = min(n, a + CHUNK)
        m = b - a
        bufs = [dev.empty(size * m) for _, size in outs]
        dev.launch(k, m, *ds.scene_args, dev.to_device(org[a:b]), dev.to_device(dirs[a:b]), *bufs)
        for (host, _), buf in zip(outs, bufs):
            host[a:b] = dev.read(buf, host[a:b].shape, host.dtype)


def intersect(scene, origins, directions, device=None, tmax=np.inf, tmin=0.0, shading: bool = False) -> Intersections:
    """Closest hit of each ray ``origins[i] + t directions[i]``, t in ``(tmin, tmax)``.

    ``scene``: a Scene, a DeviceScene (then ``device`` is ignored) or bare geometry (module
    docstring); ``device``: None, a device spec string or a :class:`~ppm_cl.device.Device`;
    ``origins``, ``directions``: (n, 3) arrays, or one (3,) vector for every ray (a (3, n) array
    is refused, not reshaped); ``tmin``/``tmax``: scalars or (n,) arrays. Wrong types raise
    TypeError and wrong shapes ValueError, naming the argument. ``shading``: also return the
    shading normals (``Intersections.shading_normal``, ``.smooth``). Returns :class:`Intersections`.
    """
    org, dirs = _rays(origins, directions, tmin, tmax)
    ds = _prepare(scene, device)
    n = len(org)
    t = np.full(n, np.inf, np.float32)
    prim = np.full(n, -1, np.int32)
    nrm = np.zeros((n, 4), np.float32)
    sh = np.zeros((n, 4), np.float32)
    if n and ds.n_prims:
        if shading:
            _launch(ds, "shade_rays", org, dirs, [(t, 4), (prim, 4), (nrm, 16), (sh, 16)])
        else:
            _launch(ds, "intersect_rays", org, dirs, [(t, 4), (prim, 4), (nrm, 16)])
    mat = np.full(n, -1, np.int32)
    hit = prim >= 0
    mat[hit] = ds.prim_mat_host[prim[hit]]
    out = Intersections(t=t, prim=prim, normal=nrm[:, :3].copy(), material=mat)
    if shading:
        out.shading_normal, out.smooth = sh[:, :3].copy(), sh[:, 3] > 0
    return out


def occluded(scene, origins, directions, device=None, tmax=np.inf, tmin=0.0) -> np.ndarray:
    """Whether anything is hit along each ray with t in ``(tmin, tmax)``: (n,) bool.

    Arguments as for :func:`intersect`.
    """
    org, dirs = _rays(origins, directions, tmin, tmax)
    ds = _prepare(scene, device)
    occ = np.zeros(len(org), np.int32)
    if len(org) and ds.n_prims:
        _launch(ds, "occluded_rays", org, dirs, [(occ, 4)])
    return occ.astype(bool)


def visible_from_point(ds: DeviceScene, pos, nrm, n: int, target, eps: float, out=None) -> np.ndarray:
    """(n,) bool: whether each of ``n`` points already on the device (``pos``, ``nrm``: float4
    buffers, ``nrm.w > 0`` where there is a point; the eye pass's hitpoint buffers) sees ``target``
    (3,) from the side its normal faces, farther than ``eps`` and with nothing in between (one
    shadow ray each, ``visible_from_point`` in cl/trace.cl; no rays cross to the device). ``out``:
    an n-byte device buffer to reuse."""
    dev = ds.device
    out = dev.empty(max(int(n), 1)) if out is None else out
    if n:
        t = np.zeros(4, np.float32)
        t[:3] = np.asarray(target, np.float32).reshape(3)
        dev.launch(dev.kernel("trace.cl", "visible_from_point"), int(n), *ds.scene_args, pos, nrm, t,
                   np.float32(eps), out)
    return dev.read(out, int(n), np.int8).astype(bool) if n else np.zeros(0, bool)

"""The device side of one progressive pass: eye pass, photon pass, grid build, gather.

:class:`PassKernels` owns the device buffers (sized once, reused every pass, so memory does not
grow with the number of passes) and launches the kernels of ``cl/eye.cl``, ``cl/photons.cl`` and
``cl/gather.cl``. Only per-pixel reductions and the photon grid keys cross to the host.

Grids: the photon pass writes each stored photon's keys for two hash grids, the radiance grid
(every photon, cells sized to the radiance radius) and the Laplacian grid (the photons of every
``laplacian_every``-th path, cells sized to the larger Laplacian radius). For each grid the host
sorts the keys (numpy, stable, so the order is deterministic) and uploads the order and the bucket
starts; ``permute_photons`` reorders the photon data on the device so that the gather reads each
bucket contiguously. The subset keeps the Laplacian's cost near the radiance's although its
radius is several times larger (docs/performance.md measures it).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pyopencl as cl

from . import smoothing
from .device import Device
from .scene.buffers import DeviceScene
from .scene.types import Scene

EMPTY_KEY = np.uint32(0xFFFFFFFF)
F4 = 16  # bytes of a float4


@dataclass
class EyeResult:
    weight: np.ndarray    # (P, 3) float32: path throughput times the diffuse BRDF (0 where invalid)
    valid: np.ndarray     # (P,) bool: a diffuse hitpoint was found
    direct: np.ndarray    # (P, 3) float32: emission seen directly or through specular chains


@dataclass
class GatherResult:
    flux: np.ndarray      # (P, 3) float32: sum K(t) Phi within R (no eye weight)
    count: np.ndarray     # (P,) float32: photons within R
    lap: np.ndarray       # (P, 3) float32: sum dK(t) Phi within R_lap
    lap_count: np.ndarray # (P,)


@dataclass
class StageTimes:
    eye: float = 0.0
    photons: float = 0.0
    grid: float = 0.0
    gather: float = 0.0
    stored: int = 0

    def as_dict(self):
        return {"eye": self.eye, "photons": self.photons, "grid": self.grid, "gather": self.gather}


def camera_vectors(scene: Scene, width: int, height: int):
    cam = scene.camera
    f, r, u = cam.frame()
    ty = np.tan(np.radians(cam.fov_y) / 2.0)
    tx = ty * width / height
    pack = lambda v: np.array([*v, 0.0], np.float32)  # noqa: E731
    return pack(cam.position), pack(f), pack(r * tx), pack(u * ty)


def next_pow2(n: int) -> int:
    return 1 << max(10, int(np.ceil(np.log2(max(n, 1)))))


class PhotonGrid:
    """One hash grid over (a subset of) a pass's photons, on the device."""

    def __init__(self, device: Device, n_slots: int, table_size: int, permute):
        self.device, self.table_size, self.k_permute = device, table_size, permute
        self.mask = np.uint32(table_size - 1)
        self.pos, self.pow, self.dir = (device.empty(n_slots * F4) for _ in range(3))
        self.order = device.empty(n_slots * 4)
        self.cell_start = device.empty((table_size + 1) * 4)
        self.params = np.zeros(4, np.float32)      # origin xyz, cell size

    def place(self, origin: np.ndarray, radius: float):
        """Cells twice the given radius: any size is correct (the gather visits every cell its
        search sphere overlaps); this one keeps that to about eight cells."""
        cell = float(max(2.0 * radius, 1e-6))
        self.params = np.array([*(origin - cell), cell], np.float32)

    def build(self, keys: np.ndarray, src) -> int:
        """Sort the photons ``src`` = (pos, pow, dir) buffers by ``keys``; returns how many."""
        idx = np.flatnonzero(keys != EMPTY_KEY)
        order = idx[np.argsort(keys[idx], kind="stable")].astype(np.uint32)
        counts = np.bincount(keys[order], minlength=self.table_size)
        start = np.zeros(self.table_size + 1, np.uint32)
        np.cumsum(counts, out=start[1:])
        d = self.device
        if len(order):
            cl.enqueue_copy(d.queue, self.order, order)
            d.launch(self.k_permute, len(order), self.order, *src, self.pos, self.pow, self.dir)
        cl.enqueue_copy(d.queue, self.cell_start, start)
        return len(order)

    @property
    def args(self) -> tuple:
        return (self.pos, self.pow, self.dir, self.cell_start, self.params)


@dataclass
class PassKernels:
    device: Device
    scene: Scene
    width: int
    height: int
    photons_per_pass: int
    kernel: smoothing.Kernel
    laplacian_kernel: smoothing.Kernel
    photon_slots: int = 6
    eye_depth: int = 16
    photon_depth: int = 12
    laplacian_every: int = 8
    laplacian: bool = True             # False: radiance only (no error estimation)
    dscene: DeviceScene | None = None
    times: StageTimes = field(default_factory=StageTimes)

    def __post_init__(self):
        dev = self.device
        if self.dscene is None:
            self.dscene = DeviceScene(dev, self.scene)
        lo, hi = self.scene.bounds()
        self.scene_min = lo
        self.total_scalar_power = float(np.mean(self.scene.total_power()))
        self.eps = np.float32(1e-4 * max(float(np.linalg.norm(hi - lo)), 1e-6))
        P = self.n_pixels
        S = self.photons_per_pass * self.photon_slots
        table = next_pow2(2 * self.photons_per_pass)
        self.mask = np.uint32(table - 1)
        self.hp_pos, self.hp_nrm, self.hp_wgt, self.direct = (dev.empty(P * F4) for _ in range(4))
        self.ph = tuple(dev.empty(S * F4) for _ in range(3))          # pos, pow, dir in slot order
        self.ph_key, self.ph_lkey = dev.empty(S * 4), dev.empty(S * 4)
        self.r2_buf, self.rl2_buf = dev.empty(P * 4), dev.empty(P * 4)
        self.out_flux, self.out_lap = dev.empty(P * F4), dev.empty(P * F4)
        sdef = smoothing.defines(self.kernel, self.laplacian_kernel)
        self.k_eye = dev.kernel("eye.cl", "eye_pass")
        self.k_photons = dev.kernel("photons.cl", "trace_photons")
        permute = dev.kernel("gather.cl", "permute_photons", sdef)
        self.k_gather = dev.kernel("gather.cl", "gather", sdef)
        self.grid = PhotonGrid(dev, S, table, permute)
        self.lgrid = PhotonGrid(dev, -(-self.photons_per_pass // self.laplacian_every) * self.photon_slots, table, permute)
        self.cam = camera_vectors(self.scene, self.width, self.height)
        self._keys = np.empty(S, np.uint32)
        self._lkeys = np.empty(S, np.uint32)

    @property
    def n_pixels(self) -> int:
        return self.width * self.height

    # --- eye pass --------------------------------------------------------------------
    def eye(self, seed: int, pass_index: int, jitter: bool) -> EyeResult:
        t0 = time.perf_counter()
        d, ds = self.device, self.dscene
        d.launch(self.k_eye, self.n_pixels, *ds.scene_args, ds.materials, ds.prim_mat, *self.cam,
                 np.int32(self.width), np.int32(self.height), np.uint32(seed), np.uint32(pass_index),
                 np.int32(jitter), np.int32(self.eye_depth), self.eps,
                 self.hp_pos, self.hp_nrm, self.hp_wgt, self.direct)
        P = self.n_pixels
        wgt = d.read(self.hp_wgt, (P, 4), np.float32)
        nrm = d.read(self.hp_nrm, (P, 4), np.float32)
        direct = d.read(self.direct, (P, 4), np.float32)
        self.times.eye += time.perf_counter() - t0
        return EyeResult(wgt[:, :3], nrm[:, 3] > 0, direct[:, :3])

    # --- photon pass and grids -----------------------------------------------------------
    def set_grid(self, r2: np.ndarray, rl2: np.ndarray, valid: np.ndarray):
        """Size both grids' cells from the mean radii of the valid hitpoints."""
        sel = valid if valid.any() else slice(None)
        self.grid.place(self.scene_min, float(np.sqrt(r2[sel]).mean()))
        self.lgrid.place(self.scene_min, float(np.sqrt(rl2[sel]).mean()))

    def photons(self, seed: int, pass_index: int, n_photons: int | None = None, index_offset: int = 0,
                n_total: int | None = None) -> int:
        """Trace one pass of photons and build both grids. Returns the number of stored photons."""
        n = self.photons_per_pass if n_photons is None else n_photons
        n_total = n if n_total is None else n_total
        t0 = time.perf_counter()
        d, ds = self.device, self.dscene
        d.launch(self.k_photons, n, *ds.scene_args, ds.materials, ds.prim_mat, ds.emitters, ds.emitter_cdf,
                 np.int32(ds.n_emitters), np.float32(self.total_scalar_power), np.float32(1.0 / n_total),
                 np.uint32(seed), np.uint32(pass_index), np.uint32(index_offset),
                 np.int32(self.photon_depth), np.int32(self.photon_slots), self.eps,
                 self.grid.params, self.lgrid.params, self.mask, np.int32(self.laplacian_every),
                 *self.ph, self.ph_key, self.ph_lkey)
        m = n * self.photon_slots
        keys, lkeys = self._keys[:m], self._lkeys[:m]
        cl.enqueue_copy(d.queue, keys, self.ph_key)
        cl.enqueue_copy(d.queue, lkeys, self.ph_lkey)
        t1 = time.perf_counter()
        self.times.photons += t1 - t0
        stored = self.grid.build(keys, self.ph)
        if self.laplacian:
            self.lgrid.build(lkeys, self.ph)
        self.times.grid += time.perf_counter() - t1
        self.times.stored += stored
        return stored

    # --- gather ------------------------------------------------------------------------
    def gather(self, r2: np.ndarray, rl2: np.ndarray) -> GatherResult:
        t0 = time.perf_counter()
        d = self.device
        cl.enqueue_copy(d.queue, self.r2_buf, np.ascontiguousarray(r2, np.float32))
        cl.enqueue_copy(d.queue, self.rl2_buf, np.ascontiguousarray(rl2, np.float32))
        d.launch(self.k_gather, self.n_pixels, self.hp_pos, self.hp_nrm, self.r2_buf, self.rl2_buf,
                 *self.grid.args, *self.lgrid.args, np.float32(self.laplacian_every if self.laplacian else 0), self.mask,
                 self.out_flux, self.out_lap)
        P = self.n_pixels
        flux = d.read(self.out_flux, (P, 4), np.float32)
        lap = d.read(self.out_lap, (P, 4), np.float32)
        self.times.gather += time.perf_counter() - t0
        return GatherResult(flux[:, :3], flux[:, 3], lap[:, :3], lap[:, 3])

"""The device side of one progressive pass: eye pass, photon pass, grid build, gather.

:class:`PassKernels` owns the device buffers (sized once, reused every pass, so memory does not
grow with the number of passes) and launches the kernels of ``cl/eye.cl``, ``cl/photons.cl`` and
``cl/gather.cl``. Only per-pixel reductions and the photon grid keys cross to the host.

Grid build: the photon pass writes each stored photon's hash-table key; the host sorts the keys
(numpy, stable) and uploads the order and the bucket starts; ``permute_photons`` reorders the
photon data on the device so that the gather reads each bucket contiguously.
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
        self.table_size = next_pow2(2 * self.photons_per_pass)
        self.mask = np.uint32(self.table_size - 1)
        self.hp_pos, self.hp_nrm, self.hp_wgt, self.direct = (dev.empty(P * F4) for _ in range(4))
        self.ph_pos, self.ph_pow, self.ph_dir = (dev.empty(S * F4) for _ in range(3))
        self.sp_pos, self.sp_pow, self.sp_dir = (dev.empty(S * F4) for _ in range(3))
        self.ph_key = dev.empty(S * 4)
        self.order = dev.empty(S * 4)
        self.cell_start = dev.empty((self.table_size + 1) * 4)
        self.r2_buf, self.rl2_buf = dev.empty(P * 4), dev.empty(P * 4)
        self.out_flux, self.out_lap = dev.empty(P * F4), dev.empty(P * F4)
        sdef = smoothing.defines(self.kernel, self.laplacian_kernel)
        self.k_eye = dev.kernel("eye.cl", "eye_pass")
        self.k_photons = dev.kernel("photons.cl", "trace_photons")
        self.k_permute = dev.kernel("gather.cl", "permute_photons", sdef)
        self.k_gather = dev.kernel("gather.cl", "gather", sdef)
        self.cam = camera_vectors(self.scene, self.width, self.height)
        self._keys = np.empty(S, np.uint32)
        self.grid = np.zeros(4, np.float32)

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

    # --- photon pass and grid ----------------------------------------------------------
    def set_grid(self, search_radius: np.ndarray, valid: np.ndarray):
        """Cell size twice the mean search radius of the valid hitpoints (any size is correct:
        the gather visits every cell its search sphere overlaps; this size keeps that to ~8)."""
        r = search_radius[valid] if valid.any() else np.ones(1)
        cell = float(max(2.0 * np.mean(r), 1e-6))
        self.grid = np.array([*(self.scene_min - cell), cell], np.float32)

    def photons(self, seed: int, pass_index: int, n_photons: int | None = None, index_offset: int = 0,
                n_total: int | None = None) -> int:
        """Trace one pass of photons and build the grid. Returns the number of stored photons."""
        n = self.photons_per_pass if n_photons is None else n_photons
        n_total = n if n_total is None else n_total
        t0 = time.perf_counter()
        d, ds = self.device, self.dscene
        d.launch(self.k_photons, n, *ds.scene_args, ds.materials, ds.prim_mat, ds.emitters, ds.emitter_cdf,
                 np.int32(ds.n_emitters), np.float32(self.total_scalar_power), np.float32(1.0 / n_total),
                 np.uint32(seed), np.uint32(pass_index), np.uint32(index_offset),
                 np.int32(self.photon_depth), np.int32(self.photon_slots), self.eps,
                 self.grid, self.mask, self.ph_pos, self.ph_pow, self.ph_dir, self.ph_key)
        keys = self._keys[: n * self.photon_slots]
        cl.enqueue_copy(d.queue, keys, self.ph_key)
        t1 = time.perf_counter()
        self.times.photons += t1 - t0
        stored = self.build_grid(keys)
        self.times.grid += time.perf_counter() - t1
        self.times.stored += stored
        return stored

    def build_grid(self, keys: np.ndarray) -> int:
        order = np.argsort(keys, kind="stable").astype(np.uint32)
        stored = int(np.count_nonzero(keys != EMPTY_KEY))
        order = order[:stored]
        counts = np.bincount(keys[order], minlength=self.table_size)
        start = np.zeros(self.table_size + 1, np.uint32)
        np.cumsum(counts, out=start[1:])
        d = self.device
        if stored:
            cl.enqueue_copy(d.queue, self.order, order)
            d.launch(self.k_permute, stored, self.order, self.ph_pos, self.ph_pow, self.ph_dir,
                     self.sp_pos, self.sp_pow, self.sp_dir)
        cl.enqueue_copy(d.queue, self.cell_start, start)
        return stored

    # --- gather ------------------------------------------------------------------------
    def gather(self, r2: np.ndarray, rl2: np.ndarray) -> GatherResult:
        t0 = time.perf_counter()
        d = self.device
        cl.enqueue_copy(d.queue, self.r2_buf, np.ascontiguousarray(r2, np.float32))
        cl.enqueue_copy(d.queue, self.rl2_buf, np.ascontiguousarray(rl2, np.float32))
        d.launch(self.k_gather, self.n_pixels, self.hp_pos, self.hp_nrm, self.r2_buf, self.rl2_buf,
                 self.sp_pos, self.sp_pow, self.sp_dir, self.cell_start, self.grid, self.mask,
                 self.out_flux, self.out_lap)
        P = self.n_pixels
        flux = d.read(self.out_flux, (P, 4), np.float32)
        lap = d.read(self.out_lap, (P, 4), np.float32)
        self.times.gather += time.perf_counter() - t0
        return GatherResult(flux[:, :3], flux[:, 3], lap[:, :3], lap[:, 3])

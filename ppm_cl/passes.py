"""The device side of one progressive pass: eye pass, photon pass, grid build, gather.

:class:`PassKernels` owns the device buffers (sized once, reused every pass, so memory does not
grow with the number of passes) and launches the kernels of ``cl/eye.cl``, ``cl/photons.cl`` and
``cl/gather.cl``. Only the eye pass's per-pixel results, the gather's per-pixel sums and one count
cross to the host; the photon grids are built on the device.

Grids: the photon pass writes each stored photon's keys for two hash grids, the radiance grid
(every photon, cells sized to the radiance radius) and the Laplacian grid (the photons of every
``laplacian_every``-th path, cells sized to the larger Laplacian radius). :class:`PhotonGrid`
sorts a grid's keys on the device with a stable radix sort (per-chunk histograms, a prefix sum,
an in-order scatter: no atomics, so a seed reproduces the image bit for bit), finds the bucket
starts and copies the photons into bucket order as structure-of-arrays planes, which the gather
reads eight photons at a time. The subset keeps the Laplacian's cost near half the radiance's
although its radius is twice as large (docs/performance.md measures it).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pyopencl as cl

from . import smoothing
from . import constants
from .constants import (CAPACITY_MARGIN, F4, GUIDED_GROUPS_PER_GATHER, PLANE_PAD, POOL_CHUNK, POOL_COUNTER_STRIDE,
                        POOL_SPILL, POOL_STRIPES, RADIX_CHUNKS, RADIX_MAX_BINS, RADIX_MAX_BITS, SEGMENT_MASK, laplacian_subset,
                        next_pow2, plane_stride, pool_region, pool_region_max)
from .device import Device
from .scene.buffers import DeviceScene
from .scene.types import Scene


@dataclass
class EyeResult:
    weight: np.ndarray    # (P, 3) float32: path throughput times the diffuse BRDF (0 where invalid)
    valid: np.ndarray     # (P,) bool: a diffuse hitpoint was found
    direct: np.ndarray    # (P, 3) float32: emission seen directly or through specular chains
    position: np.ndarray | None = None   # (P, 3) float32 hitpoints (read with PassKernels.read_hitpoints)
    normal: np.ndarray | None = None     # (P, 3) float32 unit normals, facing the eye ray (ditto)


@dataclass
class GatherResult:
    flux: np.ndarray      # (P, 3) float32: sum K(t) Phi within R (no eye weight)
    count: np.ndarray     # (P,) float32: photons within R
    lap: np.ndarray       # (P, 3) float32: sum dK(t) Phi within R_lap
    lap_k: np.ndarray     # (P,) float32: sum K(t) Y(Phi) within R_lap (the radiance kernel there: two-radius check; 0 for the image)


@dataclass
class StageTimes:
    eye: float = 0.0
    direct: float = 0.0   # direct light by shadow rays at the hitpoints (direct_light = "rays"; host + rays)
    photons: float = 0.0
    grid: float = 0.0
    gather: float = 0.0
    stored: int = 0
    segments: int = 0     # photon ray segments traced (counted only with PassKernels.count_segments)
    retraced: int = 0     # passes traced again because the photon pool was full (it grew)
    cpu: dict = field(default_factory=lambda: dict.fromkeys(("eye", "direct", "photons", "grid", "gather"), 0.0))
    #     ^ process CPU seconds (every thread: PoCL's and the host's) per stage

    def add(self, stage: str, t0: tuple[float, float]) -> tuple[float, float]:
        """Charge the wall and CPU time since ``t0`` (from :func:`clock`) to ``stage``; returns now."""
        now = clock()
        setattr(self, stage, getattr(self, stage) + now[0] - t0[0])
        self.cpu[stage] += now[1] - t0[1]
        return now

    def as_dict(self):
        return {"eye": self.eye, "direct": self.direct, "photons": self.photons, "grid": self.grid,
                "gather": self.gather}


def clock() -> tuple[float, float]:
    """(wall, process CPU) seconds."""
    return time.perf_counter(), time.process_time()


def camera_vectors(scene: Scene, width: int, height: int):
    cam = scene.camera
    f, r, u = cam.frame()
    ty = np.tan(np.radians(cam.fov_y) / 2.0)
    tx = ty * width / height
    pack = lambda v: np.array([*v, 0.0], np.float32)  # noqa: E731
    return pack(cam.position), pack(f), pack(r * tx), pack(u * ty)


def radix_digits(table_size: int) -> list[tuple[int, int]]:
    """(shift, mask) of each LSD radix pass over keys < table_size (a power of two)."""
    bits = max(1, int(table_size - 1).bit_length())
    passes = -(-bits // RADIX_MAX_BITS)
    per = -(-bits // passes)
    return [(k * per, (1 << per) - 1) for k in range(passes)]


class GridScratch:
    """The radix sort's key/value buffers and histograms, shared by grids that are built one after
    the other (the Laplacian grid reuses the radiance grid's). The sort ping-pongs between these and
    the grid's own position and direction planes, which hold nothing until the permutation writes
    them (:meth:`PhotonGrid.build_device`), so one key/value pair is enough. :meth:`ensure` grows them
    (their contents are dead between builds)."""

    def __init__(self, device: Device, capacity: int):
        self.device = device
        self.capacity = -1
        self.ensure(capacity)
        self.hist = device.empty(4 * RADIX_CHUNKS * RADIX_MAX_BINS)

    def ensure(self, capacity: int) -> None:
        if capacity > self.capacity:
            self.capacity = int(capacity)
            self.keys, self.vals = self.device.empty(4 * capacity), self.device.empty(4 * capacity)

    def buffers(self) -> tuple:
        return self.keys, self.vals, self.hist


def _slot_source(src) -> tuple:
    """Kernel arguments (pos, pow, dir, stride, offsets) of the photon data: ``(pos, pow, dir)``
    three float4 buffers indexed by slot, or one buffer of slots of three float4 (pos, pow, dir)."""
    if isinstance(src, cl.Buffer):
        return (src, src, src, np.uint32(3), np.uint32(0), np.uint32(1), np.uint32(2))
    pos, pw, dr = src
    return (pos, pw, dr, np.uint32(1), np.uint32(0), np.uint32(0), np.uint32(0))


def _check_alloc(device: Device, nbytes: int, what: str) -> None:
    """A buffer that grows (the photon pool, a grid) must still fit one allocation of the device."""
    limit = int(device.device.max_mem_alloc_size)
    if nbytes > limit:
        from .limits import ResourceError, fmt_bytes
        raise ResourceError(f"{what} needs {fmt_bytes(nbytes)} ({nbytes} B) for this pass's photons, but device "
                            f"{device.device.name.strip()!r} allows at most {fmt_bytes(limit)} per allocation "
                            f"(max_mem_alloc_size): lower --photons-per-pass")


def _zeros(device: Device, nbytes: int) -> cl.Buffer:
    buf = device.empty(nbytes)
    cl.enqueue_fill_buffer(device.queue, buf, np.uint32(0), 0, max(int(nbytes), 4) // 4 * 4)
    return buf


class PhotonGrid:
    """One hash grid over (a subset of) a pass's photons, built and held on the device.

    Sorted photons live in structure-of-arrays planes of ``stride`` floats: ``pos`` = x, y, z and the
    cell tag (uint bits), ``flux`` = r, g, b, ``dir`` = x, y, z; ``cell_start`` has ``table_size + 1``
    entries and ``count`` (4 bytes) the number of photons.

    ``capacity``: photons the planes hold to begin with. A build that finds more (the first scan of
    the sort counts them, and the host reads that count before anything is scattered) grows the
    planes and the scratch to ``CAPACITY_MARGIN`` times the count first (:attr:`grown` counts it),
    so no photon is ever left out; 0 sizes them at the first build."""

    def __init__(self, device: Device, capacity: int, table_size: int, scratch: GridScratch | None = None):
        if table_size & (table_size - 1):
            raise ValueError(f"table_size = {table_size}: must be a power of two")
        self.device, self.table_size = device, int(table_size)
        self.mask = np.uint32(table_size - 1)
        self.cell_start = _zeros(device, (table_size + 1) * 4)
        self.count = _zeros(device, 8)              # photons in the grid; all the last build's sort found
        self.scratch = scratch if scratch is not None else GridScratch(device, capacity)
        self.grown = 0
        self.n = 0                                  # photons of the last build
        self._alloc(int(capacity))
        self.params = np.zeros(4, np.float32)      # origin xyz, cell size
        self.digits = radix_digits(self.table_size)
        k = lambda name: device.kernel("gather.cl", name)  # noqa: E731  (no smoothing defines needed)
        self.k_hist, self.k_scan, self.k_scatter = k("radix_hist"), k("radix_scan"), k("radix_scatter")
        self.k_starts, self.k_permute, self.k_rows = k("grid_starts"), k("permute_photons"), k("planes_to_rows")

    def _alloc(self, capacity: int) -> None:
        """Planes for ``capacity`` photons (not zeroed: a build writes PLANE_PAD zeros after its last
        photon, and the gather reads no further); the scratch grows with them."""
        self.capacity = capacity
        self.stride = plane_stride(capacity)
        d = self.device
        _check_alloc(d, 4 * 4 * self.stride, "a photon grid")
        self.pos, self.flux, self.dir = d.empty(4 * 4 * self.stride), d.empty(3 * 4 * self.stride), \
            d.empty(3 * 4 * self.stride)
        self.scratch.ensure(capacity)
        self._rows = None

    def place(self, origin: np.ndarray, radius: float):
        """Cells twice the given radius: any size is correct (the gather visits every cell its
        search sphere overlaps); this one keeps that to two cells per axis, which measured best
        with the gather's eight-wide runs (docs/performance.md)."""
        cell = float(max(2.0 * radius, 1e-6))
        self.params = np.array([*(origin - cell), cell], np.float32)

    def build_device(self, keys: cl.Buffer, n_keys: int, src, counts: cl.Buffer | None = None,
                     key_stride: int = 0, slot_stride: int = 0, count_map: tuple[int, int] = (1, 0),
                     pool_chunk: cl.Buffer | None = None) -> int:
        """Build from the photon pass's keys on the device and its photon data ``src`` (three float4
        buffers (pos, pow, dir), or one buffer of interleaved entries, see :func:`_slot_source`), both
        indexed by slot (or pool entry). Returns the photon count (also in :attr:`count` on the
        device); the host waits once, for that count, after the sort's first scan.

        Without ``counts``, ``n_keys`` keys are read, key i belongs to slot i, and EMPTY_KEY ones are
        skipped. With ``counts`` (PassKernels.seg_count: the stored count of each path above bit
        COUNT_SHIFT), ``n_keys`` is a number of photon paths: path j of them is path g = j *
        count_map[0] + count_map[1] of the photon pass's launch, and only its stored photons k <
        counts[g] >> COUNT_SHIFT are read, in that order. Where they are: without ``pool_chunk`` in
        fixed slots (the sensors' crossings), key keys[k * key_stride + j] of slot k * slot_stride +
        g; with ``pool_chunk`` (the photon pool's table, cl/pool.h) in pool entry e =
        pool_entry(pool_chunk, slot_stride, g, k), whose key is keys[e] (``key_stride`` 0) or
        keys[k * key_stride + j] (the Laplacian subset's fixed key slots)."""
        n_keys = int(n_keys)
        mode = 1 if counts is None else 2 if pool_chunk is None else 3 if key_stride == 0 else 4
        d, sc = self.device, self.scratch
        cnt = counts if counts is not None else self.count       # (a valid buffer; unread in mode 1)
        extra = (cnt, pool_chunk if pool_chunk is not None else cnt, np.uint32(key_stride), np.uint32(slot_stride),
                 np.uint32(count_map[0]), np.uint32(count_map[1]))
        src_k, src_v = keys, keys              # (the first pass reads no values)
        last = len(self.digits) - 1
        for p, (shift, dmask) in enumerate(self.digits):
            d.launch(self.k_hist, RADIX_CHUNKS, src_k, np.int32(mode), np.uint32(n_keys), self.count, *extra,
                     np.uint32(shift), np.uint32(dmask), sc.hist, local=1)
            d.launch(self.k_scan, 1, sc.hist, np.uint32((dmask + 1) * RADIX_CHUNKS), self.count,
                     np.uint32(self.capacity), local=1)
            if p == 0:
                n = int(d.read(self.count, 2, np.uint32)[1])     # the photons to sort: grow before any is written
                if n > self.capacity:
                    self._alloc(int(np.ceil(n * CAPACITY_MARGIN)))
                    self.grown += 1
                    cl.enqueue_copy(d.queue, self.count, np.array([n], np.uint32))   # (the scan capped it)
                sc = self.scratch
            # the last pass sorts into the scratch, the one before it into this grid's planes (unused
            # until the permutation), and so on back
            ok, ov = (sc.keys, sc.vals) if (last - p) % 2 == 0 else (self.pos, self.dir)
            d.launch(self.k_scatter, RADIX_CHUNKS, src_k, src_v, np.int32(mode), np.uint32(n_keys), self.count, *extra,
                     np.uint32(shift), np.uint32(dmask), sc.hist, ok, ov, np.uint32(self.capacity), local=1)
            src_k, src_v, mode = ok, ov, 0
        d.launch(self.k_starts, n + 1, self.count, src_k, np.uint32(self.table_size), self.cell_start)
        d.launch(self.k_permute, n + PLANE_PAD, self.count, src_v, *_slot_source(src), self.params,
                 np.uint32(self.stride), self.pos, self.flux, self.dir)
        self.order, self.n = src_v, n   # sorted position -> slot (valid until the scratch is reused)
        return n

    def read_count(self) -> int:
        return int(self.device.read(self.count, 1, np.uint32)[0])

    def build(self, keys: np.ndarray, src) -> int:
        """Build from host keys (tests): uploads them, builds on the device, returns the count."""
        keys = np.ascontiguousarray(keys, np.uint32)
        return self.build_device(self.device.to_device(keys), len(keys), src)

    @property
    def args(self) -> tuple:
        return (self.pos, self.flux, self.dir, self.cell_start, self.params, np.uint32(self.stride))

    def _planes_as_rows(self, planes: cl.Buffer, n_planes: int) -> cl.Buffer:
        if self._rows is None:
            self._rows = self.device.empty(16 * max(self.capacity, 1))
        self.device.launch(self.k_rows, max(self.capacity, 1), planes, np.uint32(self.stride), np.int32(n_planes),
                           self._rows)
        return self._rows

    @property
    def pow(self) -> cl.Buffer:
        """The sorted photons' flux as ``capacity`` float4 rows (r, g, b, 0), assembled on demand
        for host read-back (the gather reads :attr:`flux`'s planes)."""
        return self._planes_as_rows(self.flux, 3)

    def read(self, n: int | None = None) -> dict:
        """The first ``n`` (default: all stored) sorted photons on the host: ``pos`` (n, 3),
        ``tag`` (n,) uint32, ``pow`` (n, 3), ``dir`` (n, 3), and ``cell_start`` (table_size + 1,)."""
        d = self.device
        n = self.read_count() if n is None else int(n)
        P = d.read(self.pos, (4, self.stride), np.float32)
        F = d.read(self.flux, (3, self.stride), np.float32)
        D = d.read(self.dir, (3, self.stride), np.float32)
        return {"pos": P[:3, :n].T.copy(), "tag": P[3, :n].view(np.uint32).copy(), "pow": F[:, :n].T.copy(),
                "dir": D[:, :n].T.copy(), "cell_start": d.read(self.cell_start, self.table_size + 1, np.uint32)}


@dataclass
class PassKernels:
    """One device's kernels and buffers for passes of ``photons_per_pass`` photons over a
    ``width x height`` image. The options have no defaults here: the render options
    (:class:`ppm_cl.render.RenderOptions`) are their one home."""

    device: Device
    scene: Scene
    width: int
    height: int
    photons_per_pass: int
    radiance_kernel: smoothing.Kernel  # the smoothing kernel of the radiance estimate
    laplacian_kernel: smoothing.Kernel
    photon_slots: int                  # photons stored per path at most
    eye_depth: int
    photon_depth: int
    laplacian_every: int               # the Laplacian grid holds the paths constants.in_laplacian_subset
    laplacian: bool                    # False: radiance only (no error estimation)
    dscene: DeviceScene | None = None
    times: StageTimes = field(default_factory=StageTimes)
    count_segments: bool = False       # read back the photon pass's per-photon segment counts
    sync_stages: bool = True           # wait for each stage so that StageTimes are per stage
    sensor_set: object = None          # ppm_cl.sensors.SensorSet: also record sensor-plane crossings
    sensor_slots: int = 8              # crossings stored per path (with sensor_set)
    surface_grids: bool = True         # False (no image): the surface photons' grids are not built
    edge_rays: int = 0                 # extra emission-only eye rays per pass in the marked pixels (ppm_cl/footprint.py)
    emit_bins: int = 1                 # guided emission's direction cells per axis (ppm_cl/guided.py; 1: none)
    read_hitpoints: bool = False       # the eye pass also reads back positions and normals (direct_light = "rays")
    pool_per_path: float | None = None  # photon pool entries per path to begin with (None: constants.POOL_INITIAL_PER_PATH)
    grid_per_path: float | None = None  # radiance grid capacity per path to begin with (None: the pool's)

    def __post_init__(self):
        dev = self.device
        if self.dscene is None:
            self.dscene = DeviceScene(dev, self.scene)
        lo, hi = self.scene.bounds()
        self.scene_min = lo
        self.total_scalar_power = float(np.mean(self.scene.total_power()))
        self.eps = np.float32(1e-4 * max(float(np.linalg.norm(hi - lo)), 1e-6))
        P = self.n_pixels
        N = self.photons_per_pass
        table = next_pow2(2 * N)
        self.mask = np.uint32(table - 1)
        self.hp_pos, self.hp_nrm, self.hp_wgt, self.direct = (dev.empty(P * F4) for _ in range(4))
        self.edge_px = _zeros(dev, max(P, 1))    # uchar per pixel: 1 = edge rays there (set_edge_pixels)
        # the photon pool (cl/pool.h): entries of 3 float4 (ph) and a radiance key (ph_key), stripes of
        # pool_region entries, the spill entries after them; per path the start of each of its chunks
        per_path = constants.POOL_INITIAL_PER_PATH if self.pool_per_path is None else self.pool_per_path
        self.pool_region_max = pool_region_max(N, self.photon_slots, dev.local_size)
        self.pool_region = min(pool_region(per_path * N), self.pool_region_max) if self.surface_grids else 0
        self._alloc_pool()
        self.pool_chunk = dev.empty(4 * N * -(-self.photon_slots // POOL_CHUNK))
        self.pool_ctr = dev.empty(4 * POOL_STRIPES * POOL_COUNTER_STRIDE)
        self.lap_photons = -(-N // self.laplacian_every)               # paths of the Laplacian subset
        SL = self.lap_photons * self.photon_slots
        self.ph_lkey = dev.empty(SL * 4)
        self.seg_count = dev.empty(N * 4)       # per path: stored photons << COUNT_SHIFT | ray segments
        self.r2_buf, self.rl2_buf = dev.empty(P * 4), dev.empty(P * 4)
        self.out_flux, self.out_lap = dev.empty(P * F4), dev.empty(P * F4)
        sdef = smoothing.defines(self.radiance_kernel, self.laplacian_kernel)
        self._sdef = sdef
        self.k_eye = dev.kernel("eye.cl", "eye_pass")
        self.sensor_kernels = None
        if self.sensor_set is not None:        # ppm_cl/sensors.py: the photon kernel records plane crossings
            from .sensors import SensorKernels
            self.sensor_kernels = SensorKernels(self, self.sensor_set, self.sensor_slots)
        self.photon_defines = {"PPM_SENSORS": 1} if self.sensor_set is not None else None
        if self.emit_bins > 1:                  # guided emission's direction bins: uniform until learnt
            B = self.emit_bins ** 2
            G = int(self.scene.emitter_lights().max(initial=-1)) + 1
            self.photon_defines = {**(self.photon_defines or {}), "PPM_EMIT_BINS": int(self.emit_bins)}
            self.em_group = dev.to_device(np.asarray(self.scene.emitter_lights(), np.int32))
            self.bin_cdf, self.bin_weight = dev.empty(4 * max(G * B, 1)), dev.empty(4 * max(G * B, 1))
            self.set_bins(np.tile(np.arange(1, B + 1, dtype=np.float32) / B, G), np.ones(G * B, np.float32))
        self.k_photons = dev.kernel("photons.cl", "trace_photons", self.photon_defines)
        self.k_rekey = dev.kernel("gather.cl", "rekey_photons")
        self._traced = None                    # (seed, pass, n, offset, n_total) of the photons in self.ph
        # the gather walks the image in 8 x 8 tiles (better cache reuse than rows; same sums)
        self.k_gather = dev.kernel("gather.cl", "gather", {**sdef, "GATHER_TILE_W": self.width,     # no lap_k: only
                                                           "GATHER_TILE_H": self.height, "GATHER_NO_LAP_K": 1})  # sensors use it
        self.gather_items = -(-self.width // 8) * -(-self.height // 8) * 64
        # the grids start with room for what the pool holds (their own subset for the Laplacian's)
        cap = POOL_STRIPES * self.pool_region if self.grid_per_path is None else int(self.grid_per_path * N)
        scratch = GridScratch(dev, cap)
        self.grid = PhotonGrid(dev, cap, table, scratch=scratch)
        self.lgrid = PhotonGrid(dev, -(-cap // self.laplacian_every), table, scratch=scratch)
        self.cam = camera_vectors(self.scene, self.width, self.height)

    def _alloc_pool(self) -> None:
        entries = POOL_STRIPES * self.pool_region + POOL_SPILL  # + the spill entries
        _check_alloc(self.device, 3 * F4 * entries, "the photon pool")
        self.ph = self.device.empty(3 * F4 * entries)          # entry s: float4 3s .. 3s + 2
        self.ph_key = self.device.empty(4 * entries)

    def _pool_demand(self) -> int:
        """Entries per stripe that the last photon launch reserved (counted even where they did not fit)."""
        ctr = self.device.read(self.pool_ctr, POOL_STRIPES * POOL_COUNTER_STRIDE, np.uint32)
        return int(ctr[::POOL_COUNTER_STRIDE].max()) * POOL_CHUNK

    def _reset_pool(self) -> None:
        cl.enqueue_fill_buffer(self.device.queue, self.pool_ctr, np.uint32(0), 0, 4 * POOL_STRIPES * POOL_COUNTER_STRIDE)

    def _sync(self):
        if self.sync_stages:
            self.device.queue.finish()

    def buffers(self) -> dict[str, cl.Buffer]:
        """Every device buffer this object (its grids and scene; not the sensors') holds, by name."""
        sc, ds = self.grid.scratch, self.dscene
        out = {"hitpoints (4 float4 per pixel), edge-ray marks": (self.hp_pos, self.hp_nrm, self.hp_wgt, self.direct,
                                                                   self.edge_px),
               "radii, gather output (per pixel)": (self.r2_buf, self.rl2_buf, self.out_flux, self.out_lap),
               "photon data (3 float4 per slot / pool entry)": (self.ph,), "radiance keys (uint per slot / pool entry)": (self.ph_key,),
               "pool table (uint per path and chunk), counters": (self.pool_chunk, self.pool_ctr),
               "Laplacian keys (uint per subset slot)": (self.ph_lkey,),
               "per path: stored and segment counts": (self.seg_count,),
               "radix sort scratch, histograms": sc.buffers()}
        for name, g in (("radiance", self.grid), ("Laplacian", self.lgrid)):
            out[f"{name} grid planes (10 floats per entry)"] = (g.pos, g.flux, g.dir) + \
                ((g._rows,) if g._rows is not None else ())
            out[f"{name} grid cell starts"] = (g.cell_start, g.count)
        out["scene"] = (ds.bvh_nodes, ds.bvh_prims, ds.tri_verts, ds.spheres, ds.tri_nrm, ds.materials, ds.prim_mat,
                        ds.emitters, ds.emitter_cdf, ds.emitter_weight, ds.emitter_shadow, ds.luminaires)
        if getattr(self, "_learn_planes", None):                  # guided emission's learning planes
            out["guided learning planes"] = tuple(self._learn_planes)
        if self.emit_bins > 1:                                    # guided emission's direction bins
            out["guided direction bins: tables, learning ids and values"] = (
                self.em_group, self.bin_cdf, self.bin_weight,
                *((self._bin_ids, self._bin_vals) if getattr(self, "_bin_stride", None) else ()))
        if getattr(self, "_count_ids", None):                     # guided_cost's stored counts per cell
            out["guided cost: stored photons per cell"] = (self._count_group, self._cell_count_buf)
        if getattr(self, "sums", None) is not None:               # ppm_cl.device_sums: the image's partial sums
            out["image sums: float32 partial sums, direct term (47 floats per pixel), flag"] = (
                *self.sums.bufs, self.sums.direct_buf, self.sums.flag)
        return out

    def buffer_bytes(self) -> dict[str, int]:
        """Bytes of :meth:`buffers` by name (each buffer counted once)."""
        seen, out = set(), {}
        for name, bufs in self.buffers().items():
            out[name] = 0
            for b in bufs:
                if id(b) not in seen:
                    seen.add(id(b))
                    out[name] += int(b.size)
        return out

    @property
    def device_bytes(self) -> int:
        """Bytes of every device buffer this object (and its grids, scene and sensors) holds."""
        total = sum(self.buffer_bytes().values())
        if self.sensor_kernels is not None:
            total += self.sensor_kernels.device_bytes
        return total

    @property
    def n_pixels(self) -> int:
        return self.width * self.height

    # --- eye pass --------------------------------------------------------------------
    def eye(self, seed: int, pass_index: int, jitter: int) -> EyeResult:
        """``jitter``: 0 pixel centres, 1 uniform in the pixel, 2 the pixel's Sobol point of the pass."""
        t0 = clock()
        d, ds = self.device, self.dscene
        d.launch(self.k_eye, self.n_pixels, *ds.scene_args, ds.materials, ds.prim_mat, *self.cam,
                 np.int32(self.width), np.int32(self.height), np.uint32(seed), np.uint32(pass_index),
                 np.int32(jitter), np.int32(self.eye_depth), self.eps, np.int32(self.edge_rays), self.edge_px,
                 self.hp_pos, self.hp_nrm, self.hp_wgt, self.direct)
        P = self.n_pixels
        wgt = d.read(self.hp_wgt, (P, 4), np.float32)
        nrm = d.read(self.hp_nrm, (P, 4), np.float32)
        direct = d.read(self.direct, (P, 4), np.float32)
        pos = d.read(self.hp_pos, (P, 4), np.float32)[:, :3] if self.read_hitpoints else None
        self.times.add("eye", t0)
        return EyeResult(wgt[:, :3], nrm[:, 3] > 0, direct[:, :3], pos, nrm[:, :3] if self.read_hitpoints else None)

    def set_edge_pixels(self, mask: np.ndarray) -> None:
        """The pixels whose eye pass adds ``edge_rays`` emission-only rays from the next pass on."""
        cl.enqueue_copy(self.device.queue, self.edge_px, np.ascontiguousarray(mask, np.uint8))

    # --- photon pass and grids -----------------------------------------------------------
    def set_grid(self, r2: np.ndarray, rl2: np.ndarray, valid: np.ndarray):
        """Size both grids' cells from the mean radii of the valid hitpoints."""
        sel = valid if valid.any() else slice(None)
        self.grid.place(self.scene_min, float(np.sqrt(r2[sel]).mean()))
        self.lgrid.place(self.scene_min, float(np.sqrt(rl2[sel]).mean()))

    def _photon_args(self, seed: int, pass_index: int, index_offset: int, n_total: int) -> tuple:
        """The arguments of ``trace_photons`` after ``n`` (cl/photons.cl), for a launch of paths
        ``index_offset ..`` of a pass of ``n_total`` photons; a PPM_DUMP_RAYS build takes the two
        ray buffers after them."""
        ds = self.dscene
        return (*ds.scene_args, ds.materials, ds.prim_mat, ds.emitters, ds.emitter_cdf,
                np.int32(ds.n_emitters), ds.emitter_weight, ds.emitter_shadow, ds.luminaires, np.float32(self.total_scalar_power), np.float32(1.0 / n_total),
                np.uint32(seed), np.uint32(pass_index), np.uint32(index_offset),
                np.int32(self.photon_depth), np.int32(self.photon_slots), np.uint32(self.photons_per_pass),
                np.uint32(self.lap_photons), self.eps,
                self.grid.params, self.lgrid.params, self.mask, np.int32(self.laplacian_every),
                self.ph, self.ph_key, self.ph_lkey, self.seg_count, self.pool_chunk, self.pool_ctr,
                np.uint32(self.pool_region),
                *((self.em_group, self.bin_cdf, self.bin_weight) if self.emit_bins > 1 else ()),
                *(self.sensor_kernels.photon_args() if self.sensor_kernels is not None else ()))

    def photons(self, seed: int, pass_index: int, n_photons: int | None = None, index_offset: int = 0,
                n_total: int | None = None, learn=None, reuse: bool = False) -> int:
        """Trace one pass of photons and build both grids. Returns the number of stored photons.

        ``learn`` (a ppm_cl.guided.GuidedEmission): also fill its learning planes from the
        radiance grid (before the Laplacian grid's build reuses the sort's scratch), for
        :meth:`learn_gather`.

        ``reuse``: when the buffers still hold this very pass (same seed, pass, photons and offset:
        the previous call traced it), re-key its stored photons for the grids' current placement
        (``rekey_photons``, the keys the trace would write) instead of tracing it again; the grids
        come out the same. The sensor planes' crossings are kept as traced."""
        n = self.photons_per_pass if n_photons is None else n_photons
        n_total = n if n_total is None else n_total
        t0 = clock()
        d = self.device
        traced = (int(seed), int(pass_index), int(n), int(index_offset), int(n_total))
        if reuse and self._traced == traced:
            d.launch(self.k_rekey, n, np.uint32(index_offset), np.uint32(self.photons_per_pass),
                     np.uint32(self.lap_photons), self.grid.params, self.lgrid.params, self.mask,
                     np.int32(self.laplacian_every), self.ph, self.seg_count, self.pool_chunk, self.ph_key,
                     self.ph_lkey)
        else:
            self._trace(seed, pass_index, n, index_offset, n_total)
        self._traced = traced
        self._sync()
        t1 = self.times.add("photons", t0)
        N, NL = self.photons_per_pass, self.lap_photons
        if self.sensor_kernels is not None:
            self.sensor_kernels.build(n)
        if not self.surface_grids:
            self.times.add("grid", t1)
            return 0
        stored = self.grid.build_device(self.ph_key, n, self.ph, counts=self.seg_count, slot_stride=N,
                                        pool_chunk=self.pool_chunk)
        if learn is not None:
            if getattr(learn, "bins", 1) > 1:
                self._bin_planes(learn)
            else:
                self._learning_planes(learn)
            if getattr(learn, "cost", False):
                self._cell_counts(learn)
        if self.laplacian:
            L = self.laplacian_every
            base, n_lap = laplacian_subset(index_offset, n, L)   # the launch's subset paths: base, base + L, ...
            self.lgrid.build_device(self.ph_lkey, n_lap, self.ph, counts=self.seg_count, key_stride=NL,
                                    slot_stride=N, count_map=(L, base), pool_chunk=self.pool_chunk)
        t2 = self.times.add("grid", t1)
        self.times.stored += stored
        if self.count_segments:
            self.times.segments += int((d.read(self.seg_count, n, np.uint32) & SEGMENT_MASK).sum(dtype=np.int64))
            self.times.add("photons", t2)
        return stored

    def _trace(self, seed: int, pass_index: int, n: int, index_offset: int, n_total: int) -> None:
        """The photon kernel over ``n`` paths into the pool. When the pool was too small for them (the
        stripe counters say what the launch reserved, stored or not), it grows to CAPACITY_MARGIN
        times that, once, and the launch runs again: the same random numbers, so the same paths and
        photons, now all stored (StageTimes.retraced counts it). Without the surface grids (no image)
        nothing reads the pool, which then has no room at all."""
        d = self.device
        self._reset_pool()
        d.launch(self.k_photons, n, *self._photon_args(seed, pass_index, index_offset, n_total))
        if not self.surface_grids:
            return
        need = self._pool_demand()
        if need > self.pool_region:
            self.pool_region = min(pool_region(POOL_STRIPES * need * CAPACITY_MARGIN), self.pool_region_max)
            self._alloc_pool()
            self._reset_pool()
            d.launch(self.k_photons, n, *self._photon_args(seed, pass_index, index_offset, n_total))
            self.times.retraced += 1
            if self._pool_demand() > self.pool_region:       # (cannot happen: pool_region_max bounds any pass)
                raise RuntimeError(f"photon pool: {self._pool_demand()} entries per stripe needed, "
                                   f"{self.pool_region} allocated")

    def read_photons(self, n: int | None = None) -> dict:
        """The stored photons of the last photon launch (its first ``n`` paths, default all) on the
        host, in (path, k) order: ``path`` and ``k`` (n_stored,) int, ``entry`` their pool entries,
        ``pos``, ``pow``, ``dir`` (n_stored, 3) float32, ``emitter`` (its row) and ``key`` (the
        radiance grid's) (tests and benchmarks; nothing in a pass reads the pool on the host)."""
        d = self.device
        n = self.photons_per_pass if n is None else int(n)
        N = self.photons_per_pass
        counts = (d.read(self.seg_count, N, np.uint32)[:n] >> np.uint32(constants.COUNT_SHIFT)).astype(np.int64)
        path = np.repeat(np.arange(n), counts)
        k = np.arange(len(path)) - np.repeat(np.cumsum(counts) - counts, counts)
        table = d.read(self.pool_chunk, (-(-self.photon_slots // POOL_CHUNK), N), np.uint32)
        entry = table[k // POOL_CHUNK, path].astype(np.int64) + k % POOL_CHUNK
        entries = POOL_STRIPES * self.pool_region + POOL_SPILL
        ph = d.read(self.ph, (entries, 3, 4), np.float32)[entry]
        return {"path": path, "k": k, "entry": entry, "pos": ph[:, 0, :3], "pow": ph[:, 1, :3], "dir": ph[:, 2, :3],
                "emitter": ph[:, 0, 3].astype(np.int64), "key": d.read(self.ph_key, entries, np.uint32)[entry]}

    def dump_rays(self, seed: int, pass_index: int, n_photons: int) -> tuple[np.ndarray, np.ndarray]:
        """The ray segments (origins, unit directions; (k, 3) float32) that the first ``n_photons``
        photons of a pass trace, from a build of the photon kernel that records them (benchmarks:
        the same rays for another intersector). The grids and StageTimes are left alone."""
        n = int(min(n_photons, self.photons_per_pass))
        d = self.device
        k = d.kernel("photons.cl", "trace_photons", {"PPM_DUMP_RAYS": 1, **(self.photon_defines or {})})
        self._traced = None                    # it overwrites the photon buffers
        ro, rd = d.empty(n * self.photon_depth * F4), d.empty(n * self.photon_depth * F4)
        self._reset_pool()
        cl.enqueue_fill_buffer(d.queue, rd, np.float32(0), 0, n * self.photon_depth * F4)
        d.launch(k, n, *self._photon_args(seed, pass_index, 0, self.photons_per_pass), ro, rd)
        o = d.read(ro, (n * self.photon_depth, 4), np.float32)
        dr = d.read(rd, (n * self.photon_depth, 4), np.float32)
        used = dr[:, 3] > 0
        return np.ascontiguousarray(o[used, :3]), np.ascontiguousarray(dr[used, :3])

    # --- guided emission's learning (ppm_cl/guided.py) --------------------------------------
    def _learning_planes(self, learn) -> None:
        """Per chunk of GUIDED_GROUPS_PER_GATHER light groups, three flux planes in the radiance
        grid's sorted order holding each photon's luminance(flux)^2 in its group's plane."""
        d, g = self.device, self.grid
        chunks = learn.gather_chunks
        if getattr(self, "_learn_planes", None) is None or len(self._learn_planes) != chunks \
                or self._learn_stride != g.stride:                    # (the grid grew)
            self._learn_planes = [_zeros(d, 3 * 4 * g.stride) for _ in range(chunks)]
            self._learn_stride = g.stride
            self._row_group = d.to_device(np.asarray(learn.row_group, np.int32))
            self._k_learn = d.kernel("gather.cl", "guided_planes")
        if g.n:
            for c, planes in enumerate(self._learn_planes):
                d.launch(self._k_learn, g.n, g.count, g.order, self.ph, self._row_group,
                         np.int32(c * GUIDED_GROUPS_PER_GATHER), np.uint32(g.stride), planes)

    def learn_gather(self, r2: np.ndarray, n_groups: int) -> np.ndarray:
        """(P, n_groups) float32: per hitpoint and light group, sum K Phi_Y^2 over the group's
        photons of the last pass within the radiance radius (that pass's hitpoints and grid, the
        planes of :meth:`_learning_planes`)."""
        t0 = clock()
        d, g = self.device, self.grid
        cl.enqueue_copy(d.queue, self.r2_buf, np.ascontiguousarray(r2, np.float32))
        P = self.n_pixels
        out = np.zeros((P, n_groups), np.float32)
        for c, planes in enumerate(self._learn_planes):
            d.launch(self.k_gather, self.gather_items, self.hp_pos, self.hp_nrm, self.r2_buf, self.rl2_buf,
                     g.pos, planes, g.dir, g.cell_start, g.params, np.uint32(g.stride), *self.lgrid.args,
                     np.float32(0.0), self.mask, self.out_flux, self.out_lap, local=64)
            res = d.read(self.out_flux, (P, 4), np.float32)
            lo = c * GUIDED_GROUPS_PER_GATHER
            k = min(GUIDED_GROUPS_PER_GATHER, n_groups - lo)
            out[:, lo:lo + k] = res[:, :k]
        self.times.add("gather", t0)
        return out

    def _cell_counts(self, learn) -> None:
        """guided_cost: the stored photons per (light, cell) id of this pass (gather.cl
        ``guided_cell_counts``), read by :meth:`cell_counts`."""
        d, g = self.device, self.grid
        n_ids = learn.n_groups * learn.n_cells
        if getattr(self, "_count_ids", None) != n_ids:
            self._cell_count_buf = d.empty(4 * max(n_ids, 1))
            self._count_ids = n_ids
            self._count_group = d.to_device(np.asarray(learn.row_group, np.int32))
            self._k_cell_counts = d.kernel("gather.cl", "guided_cell_counts")
        cl.enqueue_fill_buffer(d.queue, self._cell_count_buf, np.uint32(0), 0, 4 * max(n_ids, 1))
        if g.n:
            d.launch(self._k_cell_counts, g.n, g.count, g.order, self.ph, self._count_group,
                     np.int32(learn.n_cells), self._cell_count_buf)

    def cell_counts(self) -> np.ndarray:
        """(ids,) int64: the last learning pass's stored photons per (light, cell) id (guided_cost)."""
        return self.device.read(self._cell_count_buf, self._count_ids, np.uint32).astype(np.int64)

    # --- guided emission's direction bins (ppm_cl/guided.py, guided_bins) ---------------------
    def set_bins(self, cdf: np.ndarray, weight: np.ndarray) -> None:
        """The next passes' per-light cell CDFs and cell weights, (G * cells,) float32 each."""
        q = self.device.queue
        cl.enqueue_copy(q, self.bin_cdf, np.ascontiguousarray(cdf, np.float32))
        cl.enqueue_copy(q, self.bin_weight, np.ascontiguousarray(weight, np.float32))

    def _bin_planes(self, learn) -> None:
        """Each sorted photon's (light, cell) id and squared flux (gather.cl ``guided_bin_planes``)."""
        d, g = self.device, self.grid
        if getattr(self, "_bin_stride", None) != g.stride:          # first use, or the grid grew
            self._bin_ids, self._bin_vals = d.empty(4 * g.stride), d.empty(4 * g.stride)
            self._bin_stride = g.stride
            self._row_group = d.to_device(np.asarray(learn.row_group, np.int32))
            self._k_bin_planes = d.kernel("gather.cl", "guided_bin_planes")
            self._k_bin_gather = d.kernel("gather.cl", "guided_bins_gather",
                                          {**self._sdef, "GUIDED_BIN_CHUNK": constants.GUIDED_BIN_CHUNK})
        self._bin_n = int(g.n)
        if g.n:
            phi0 = self.total_scalar_power / max(self.photons_per_pass, 1)
            d.launch(self._k_bin_planes, g.n, g.count, g.order, self.ph, self._row_group, np.int32(learn.n_cells),
                     np.float32(1.0 / phi0 if phi0 > 0 else 1.0), self._bin_ids, self._bin_vals)

    def learn_bins(self, r2: np.ndarray, factor: np.ndarray, n_ids: int) -> np.ndarray:
        """(n_ids,) float64: per (light, cell) id, sum over hitpoints p of factor_p sum K^2 (Phi_Y /
        Phi_0)^2 over the id's photons of the last pass within R_p (that pass's hitpoints and grid;
        Phi_0 = total scalar power / photons of this device). ``factor`` is scaled into float32 and back."""
        t0 = clock()
        d, g = self.device, self.grid
        out = np.zeros(n_ids)
        factor = np.asarray(factor, np.float64)
        top = float(factor.max(initial=0.0))
        if not getattr(self, "_bin_n", 0) or not top > 0 or not np.isfinite(top):
            return out
        cl.enqueue_copy(d.queue, self.r2_buf, np.ascontiguousarray(r2, np.float32))
        cw = d.to_device(np.ascontiguousarray(factor / top, np.float32))
        P, per, C = self.n_pixels, constants.GUIDED_BIN_HITPOINTS, constants.GUIDED_BIN_CHUNK
        items = -(-P // per)
        res = d.empty(4 * items * C)
        for id0 in range(0, n_ids, C):
            d.launch(self._k_bin_gather, items, np.int32(P), np.int32(per), self.hp_pos, self.hp_nrm, self.r2_buf, cw,
                     g.pos, g.dir, g.cell_start, g.params, np.uint32(g.stride), self.mask, self._bin_ids,
                     self._bin_vals, np.uint32(id0), res)
            part = d.read(res, (items, C), np.float32).astype(np.float64).sum(axis=0)
            k = min(C, n_ids - id0)
            out[id0:id0 + k] = part[:k]
        phi0 = self.total_scalar_power / max(self.photons_per_pass, 1)
        self.times.add("gather", t0)
        return out * top * phi0 ** 2

    # --- gather ------------------------------------------------------------------------
    def gather(self, r2: np.ndarray, rl2: np.ndarray, read: bool = True) -> GatherResult | None:
        """Both gathers at this pass's hitpoints for these radii; ``read`` False leaves the result in
        ``out_flux``/``out_lap`` (:meth:`read_gather`) and returns None."""
        t0 = clock()
        d = self.device
        cl.enqueue_copy(d.queue, self.r2_buf, np.ascontiguousarray(r2, np.float32))
        cl.enqueue_copy(d.queue, self.rl2_buf, np.ascontiguousarray(rl2, np.float32))
        d.launch(self.k_gather, self.gather_items, self.hp_pos, self.hp_nrm, self.r2_buf, self.rl2_buf,
                 *self.grid.args, *self.lgrid.args, np.float32(self.laplacian_every if self.laplacian else 0), self.mask,
                 self.out_flux, self.out_lap, local=64)
        if not read:
            d.queue.finish()                       # the stage's time is the kernel's, as when it is read
            self.times.add("gather", t0)
            return None
        out = self.read_gather()
        self.times.add("gather", t0)
        return out

    def read_gather(self) -> GatherResult:
        """The last gather's result, read back."""
        d, P = self.device, self.n_pixels
        flux = d.read(self.out_flux, (P, 4), np.float32)
        lap = d.read(self.out_lap, (P, 4), np.float32)
        return GatherResult(flux[:, :3], flux[:, 3], lap[:, :3], lap[:, 3])

"""Illuminance sensors: plane-crossing photons, direct light by shadow rays, and the error bound per point.

A sensor (``[[sensors]]``, :mod:`ppm_cl.scene.sensors`) is a virtual rectangle with a grid of
measurement points. What is measured at a point x is the irradiance on the plane from its
measuring side,

    E(x) = E_direct(x) + E_photons(x),

* ``E_direct`` from every point, spot (and, through :func:`ppm_cl.direct.point_source`,
  luminaire) light by one shadow ray each, exactly, and from area lights by sampling each pass
  (:class:`ppm_cl.direct.DirectLight`); option ``sensor_direct = "photons"`` leaves it to the
  photons instead (the check against closed forms uses both);
* ``E_photons`` a kernel estimate of the photons that cross the plane from the measuring side
  (``cl/sensors.h``: recorded in the photon pass without changing the paths; only segments after
  a bounce, diffuse or specular -- caustics included -- when shadow rays do the direct part), on
  the plane in its own frame: ``E_j(x) = sum_p K(|x - x_p| / R_j) Phi_p / R_j^2`` (the kernel
  integrates to 1 over the unit disc, so this is flux per area; no cosine, no BRDF: a crossing
  photon's flux already counts per unit *plane* area).

The same machinery as the image does the rest (reused, not copied): the crossings go into two
:class:`~ppm_cl.passes.PhotonGrid` hash grids (radiance radius and Laplacian radius; the
Laplacian uses every crossing, they are few), gathered by ``gather.cl``'s ``gather`` kernel at
the points (the "hitpoints": position in the plane's frame, normal (0, 0, 1), weight 1); a second
:class:`~ppm_cl.progressive.Progressive` over the points (global radius schedule) keeps the
per-pass float64 sums, and :func:`~ppm_cl.estimate.estimate` gives the Laplacian on the plane, the
bias ``1/2 k2 R^2 Delta E``, the variance of the paired bias-corrected per-pass samples (which holds
the area lights' sampling variance too: each pass's sample is photon part + that pass's direct
sample) and the Student-t bound at the chosen confidence, **per point**.

Initial radius (:meth:`SensorStats.initial_radius`): from the sensor's own photon density, as the
image does it (a pilot pass, pass index 0; ``R^2 <- k R^2 / n`` from the sensor-average
``R^2 = k A / (pi n)``, k = ``radius_photons``), but at most two point spacings (so that the
first passes do not average over a patch the grid resolves into many points) and at least a
hundredth of one; with no crossing at all, one spacing. ``sensor_radius`` overrides it.

Where the bias model fails (``flag`` per point):

* the plane's own edges: not a failure here -- crossings are recorded over the rectangle grown by a
  guard band of the largest (Laplacian) initial radius, so no disc is cut by the rectangle;
* walls, a desk or anything else that cuts the plane (``cut``): 32 in-plane rays from each point
  find the nearest geometry in the plane; while it is closer than the current Laplacian radius
  the disc is cut (no photon beyond the wall, a density step at it), the estimate is biased low
  and the curvature model does not describe it: flagged. The flag clears itself as the radius
  shrinks below the distance. (The remedy is the standard's own: leave a border zone.)
* shadow and caustic edges in the photon part (``curvature``): the image's curvature test
  (:meth:`ErrorEstimate.flagged`: the change the measured Laplacian implies across its disc above
  3 %), with its neighbour filter and a dilation of the Laplacian radius in point spacings on the
  sensor's grid (neither on a grid coarser than the Laplacian's disc). Hard shadows of point and spot lights
  never trip it with shadow rays: the direct part is exact and has no kernel.

* structure finer than the Laplacian's disc (``structure``): the two-radius check
  (:meth:`ErrorEstimate.structure`) compares each pass's plain estimate at R with the radiance
  kernel's at R_lap. Where radiance is quadratic over that disc they differ by
  ``1/2 k2 (R^2 - R_lap^2) DL`` only. Where the unexplained difference is significant (3.9
  sigma) and as large as the bound, the bound does not know. This is what fires on the headlamp's
  1.2 cm rings (scenes/headlamp-line.toml), which the Laplacian averages away.

The target counts as met only while at most ``max_flagged`` of the points are flagged, as for
pixels.

Simultaneous bound (:func:`simultaneous_level`): the per-point bound holds for each point at
confidence 1 - beta; "every point within its bound" at 1 - beta needs each point at the Sidak
level ``(1 - beta)^(1/P)`` (default; by Sidak's inequality this holds for two-sided intervals of
jointly normal errors whatever their correlation, and neighbouring points do share photons, which
only makes it conservative) or Bonferroni's ``1 - beta / P`` (any dependence, slightly wider).

Summaries (:meth:`SensorStats.summary`; confidence 1 - beta):

* ``E_avg`` = mean of the grid points' estimates; its per-pass paired samples (the mean over the
  points of each pass's bias-corrected sample) are independent between passes, so the Student-t
  interval ``|B_avg| + t s_avg`` accounts for the points' shared photons exactly;
* ``E_min`` (and ``E_max``) = the smallest (largest) point estimate. The minimum of noisy values is
  biased low (E[min] < min E), so the interval is not built around it: with simultaneous per-point
  bounds ``b_p`` every true value lies in ``[E_p - b_p, E_p + b_p]`` at 1 - beta, hence the true
  minimum over the grid lies in ``[min_p (E_p - b_p), min_p (E_p + b_p)]`` at 1 - beta (likewise the
  maximum); the upper end does not inherit the low bias;
* ``U0 = E_min / E_avg``: ``[min_lo / avg_hi, min_hi / avg_lo]`` from the two intervals at
  1 - beta / 2 each (Bonferroni: jointly >= 1 - beta).

Units: the per-point values are luminance-weighted irradiance in W/m^2, times 179 lm/W for
illuminance (lux), times the sensor's maintenance factor.
"""
from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from . import lazy
from .constants import COUNT_SHIFT, F4, SEGMENT_MASK, SHADOW_SENSORS, next_pow2
from .direct import DirectLight
from .errors import PpmClError
from .estimate import ErrorEstimate, estimate, percentiles
from .passes import GatherResult, GridScratch, PhotonGrid
from .photometry import LUMINOUS_EFFICACY
from .progressive import LUMA, Progressive, ProgressiveState

SIMULTANEOUS = ("sidak", "bonferroni")
SENSOR_DIRECT = ("shadow-rays", "photons")
#: In-plane rays per point for the cut-disc test.
CUT_RAYS = 32
#: The initial radius is at most this many point spacings (and at least 1 % of one).
MAX_SPACINGS = 2.0
UNITS = {"illuminance": "lux", "irradiance": "W/m^2"}


class SensorError(PpmClError, ValueError):
    """A sensor option or set-up that cannot work (no sensors for a sensor target, ...)."""


def simultaneous_level(confidence: float, n: int, method: str = "sidak") -> float:
    """The per-point confidence at which ``n`` two-sided bounds hold together at ``confidence``."""
    n = max(int(n), 1)
    if method == "sidak":
        return float(confidence ** (1.0 / n))
    if method == "bonferroni":
        return float(1.0 - (1.0 - confidence) / n)
    raise ValueError(f"simultaneous = {method!r}: choose one of {SIMULTANEOUS}")


class SensorSet:
    """The points of every sensor, concatenated: sensor k's are ``slices[k]``, its grid points
    first (``k = j nx + i``), then its test points."""

    def __init__(self, sensors):
        self.sensors = list(sensors)
        counts = [s.n_points for s in self.sensors]
        self.offsets = np.concatenate([[0], np.cumsum(counts)]).astype(int)
        self.slices = [slice(int(a), int(b)) for a, b in zip(self.offsets[:-1], self.offsets[1:])]
        self.grid_slices = [slice(int(a), int(a) + s.n_grid) for a, s in zip(self.offsets[:-1], self.sensors)]
        self.n_points = int(self.offsets[-1])
        self.local = np.concatenate([s.local() for s in self.sensors])
        self.world = np.concatenate([s.world() for s in self.sensors])
        self.normals = np.concatenate([np.tile(s.normal, (s.n_points, 1)) for s in self.sensors])
        self.index = np.concatenate([np.full(s.n_points, k) for k, s in enumerate(self.sensors)])
        self.is_grid = np.concatenate([np.arange(s.n_points) < s.n_grid for s in self.sensors])
        self.diag = max(float(np.hypot(*s.size)) for s in self.sensors)
        #: z of sensor k's plane in the grid: radii and guard bands never exceed one diagonal
        self.sep = 8.0 * self.diag
        self.margin = np.array([0.25 * np.hypot(*s.size) for s in self.sensors])
        self.scale = np.array([(LUMINOUS_EFFICACY if s.quantity == "illuminance" else 1.0) * s.maintenance_factor
                               for s in self.sensors])

    def table(self) -> np.ndarray:
        """(4 S, 4) float32: per sensor (corner, z), (e1, |u|), (e2, |v|), (n, guard band)."""
        rows = []
        for k, s in enumerate(self.sensors):
            lu, lv = s.size
            rows += [[*s.corner, k * self.sep], [*s.e1, lu], [*s.e2, lv], [*s.normal, self.margin[k]]]
        return np.asarray(rows, np.float32)

    def hitpoints(self) -> tuple[np.ndarray, np.ndarray]:
        """(P, 4) positions (s, t, z, 0) in the grid's frame and (P, 4) normals (0, 0, 1, 1)."""
        pos = np.zeros((self.n_points, 4), np.float32)
        pos[:, :2] = self.local
        pos[:, 2] = (self.index * self.sep).astype(np.float32)
        nrm = np.zeros((self.n_points, 4), np.float32)
        nrm[:, 2] = nrm[:, 3] = 1.0
        return pos, nrm

    def names(self) -> list[str]:
        return [s.name for s in self.sensors]


class SensorKernels:
    """One device's sensor buffers: crossing slots, the two sensor grids, the gather at the points.
    ``pk`` is the device's :class:`~ppm_cl.passes.PassKernels` (its photon kernel is built with
    ``PPM_SENSORS`` and passes :meth:`photon_args` after its own)."""

    def __init__(self, pk, sset: SensorSet, slots: int):
        dev = self.device = pk.device
        self.pk = pk
        self.sset, self.slots = sset, int(slots)
        N = self.N = pk.photons_per_pass
        S = N * self.slots
        if S + 1024 > 2 ** 31 - 1:
            raise SensorError(f"photons_per_pass x sensor_slots = {N} x {slots} = {S}: the kernels index slots "
                              f"with 32-bit ints")
        self.sph = dev.empty(3 * S * F4)
        self.key, self.lkey = dev.empty(S * 4), dev.empty(S * 4)
        self.info = dev.empty(N * 4)
        table = next_pow2(2 * N)
        scratch = GridScratch(dev, S)
        self.grid = PhotonGrid(dev, S, table, scratch=scratch)
        self.lgrid = PhotonGrid(dev, S, table, scratch=scratch)
        self.mask = np.uint32(table - 1)
        pos, nrm = sset.hitpoints()
        P = sset.n_points
        self.hp_pos, self.hp_nrm = dev.to_device(pos), dev.to_device(nrm)
        self.r2_buf, self.rl2_buf = dev.empty(P * 4), dev.empty(P * 4)
        self.out_flux, self.out_lap = dev.empty(P * F4), dev.empty(P * F4)
        from . import smoothing
        self.k_gather = dev.kernel("gather.cl", "gather", smoothing.defines(pk.radiance_kernel, pk.laplacian_kernel))
        self.set_table(sset.table())
        self.place(0.05 * sset.diag, 0.05 * sset.diag)
        self.crossed = 0                  # crossings of the last pass, recorded or not
        self.stored = 0

    def set_table(self, table: np.ndarray):
        self.table = self.device.to_device(np.ascontiguousarray(table, np.float32))

    def set_shadowed(self, flags: np.ndarray):
        """Photons of the emitter rows where ``flags`` is set skip their first segment's crossings
        (the direct part comes from shadow rays): ``DeviceScene.set_shadowed``'s sensor bit."""
        self.pk.dscene.set_shadowed(flags, SHADOW_SENSORS)

    def place(self, radius: float, lap_radius: float):
        origin = np.array([-self.sset.diag, -self.sset.diag, -self.sset.diag])
        self.grid.place(origin, radius)
        self.lgrid.place(origin, lap_radius)

    def photon_args(self) -> tuple:
        """``SENSOR_PARAMS`` of cl/sensors.h."""
        return (self.table, np.int32(len(self.sset.sensors)), np.int32(self.slots),
                self.grid.params, self.lgrid.params, self.mask, self.sph, self.key, self.lkey, self.info)

    def build(self, n: int):
        """Both sensor grids from the crossings of the launch just traced (``n`` paths)."""
        N = self.N
        self.grid.build_device(self.key, n, self.sph, counts=self.info, key_stride=N, slot_stride=N)
        self.lgrid.build_device(self.lkey, n, self.sph, counts=self.info, key_stride=N, slot_stride=N)
        info = self.device.read(self.info, n, np.uint32)
        self.crossed = int((info & SEGMENT_MASK).sum(dtype=np.int64))
        self.stored = int((info >> COUNT_SHIFT).sum(dtype=np.int64))

    def gather(self, r2: np.ndarray, rl2: np.ndarray) -> GatherResult:
        import pyopencl as cl
        d, P = self.device, self.sset.n_points
        cl.enqueue_copy(d.queue, self.r2_buf, np.ascontiguousarray(r2, np.float32))
        cl.enqueue_copy(d.queue, self.rl2_buf, np.ascontiguousarray(rl2, np.float32))
        d.launch(self.k_gather, P, self.hp_pos, self.hp_nrm, self.r2_buf, self.rl2_buf, *self.grid.args,
                 *self.lgrid.args, np.float32(1.0), self.mask, self.out_flux, self.out_lap)
        flux = d.read(self.out_flux, (P, 4), np.float32)
        lap = d.read(self.out_lap, (P, 4), np.float32)
        return GatherResult(flux[:, :3], flux[:, 3], lap[:, :3], lap[:, 3])

    def read_crossings(self) -> np.ndarray:
        """(n, 3) the stored crossings of the last pass in the grid's frame (s, t, z)."""
        return self.grid.read()["pos"]

    @property
    def device_bytes(self) -> int:
        bufs = [self.sph, self.key, self.lkey, self.info, self.hp_pos, self.hp_nrm, self.r2_buf, self.rl2_buf,
                self.out_flux, self.out_lap, *self.grid.scratch.buffers()]
        for g in (self.grid, self.lgrid):
            bufs += [g.pos, g.flux, g.dir, g.cell_start, g.count]
        return int(sum(b.size for b in bufs))


@dataclass
class PointTable:
    """Per-point results of all sensors in their units (lux or W/m^2, maintenance factor applied)."""

    E: np.ndarray
    bias: np.ndarray
    noise: np.ndarray
    bound: np.ndarray
    direct: np.ndarray
    photons: np.ndarray
    curvature: np.ndarray     # bool: the curvature flag
    cut: np.ndarray           # bool: the disc is cut by geometry in the plane
    relative_floor: np.ndarray  # per point: the floor of the relative error (1e-3 of its sensor's mean)
    structure: np.ndarray | None = None  # bool: the two-radius check (ErrorEstimate.structure)

    @property
    def flagged(self) -> np.ndarray:
        f = self.curvature | self.cut
        return f if self.structure is None else f | self.structure

    def per_point(self, which: str, relative: bool) -> np.ndarray:
        v = np.abs(getattr(self, which))
        return v / np.maximum(np.abs(self.E), self.relative_floor) if relative else v


def _head(est: ErrorEstimate, n: int) -> ErrorEstimate:
    """The estimate of the first ``n`` points (a sensor's grid without its test points)."""
    kw = {}
    for f in dataclasses.fields(est):
        v = getattr(est, f.name)
        kw[f.name] = v[:n] if isinstance(v, np.ndarray) else v
    return ErrorEstimate(**kw)


class SensorStats:
    """The sensors of a :class:`~ppm_cl.render.Renderer`: their points, direct light, radii,
    progressive sums and estimates. Built by the Renderer after its devices and image radius."""

    def __init__(self, renderer, state: dict | None = None):
        self.r = renderer
        o = renderer.options
        self.sset: SensorSet = renderer.sensor_set
        self.kernels: list[SensorKernels] = [k.sensor_kernels for k in renderer.group.kernels]
        pk = renderer.pass_kernels
        self.direct = None
        if o.sensor_direct == "shadow-rays":
            self.direct = DirectLight(renderer.scene, pk.dscene, self.sset.world, self.sset.normals, float(pk.eps),
                                      o.sensor_area_samples)
            for k in self.kernels:
                k.set_shadowed(self.direct.shadowed_rows())
        self.k2 = renderer.radiance_kernel.k2
        self.cut_distance = self._cut_distance()
        n_s = len(self.sset.sensors)
        if state:
            self.load(state)
        else:
            r1 = self.initial_radius()
            r1_sq = r1 * r1
            self.progressive = Progressive(ProgressiveState.new(r1_sq, r1_sq * o.laplacian_radius_scale ** 2),
                                           "global", o.alpha, o.alpha_laplacian)
            self.avg_x, self.avg_xx = np.zeros(n_s), np.zeros(n_s)
        rl1 = np.sqrt(self.state.rl1_sq)
        self.sset.margin = np.array([1.01 * rl1[sl].max() for sl in self.sset.slices])
        for k in self.kernels:
            k.set_table(self.sset.table())
        self.last_crossed, self.last_stored = 0, 0

    # --- set-up -----------------------------------------------------------------------------------
    def _cut_distance(self) -> np.ndarray:
        """(P,) distance in the plane from each point to the nearest geometry (inf: none)."""
        from .intersect import intersect
        ss = self.sset
        phi = 2.0 * np.pi * (np.arange(CUT_RAYS) + 0.5) / CUT_RAYS
        out = np.full(ss.n_points, np.inf)
        ds = self.r.pass_kernels.dscene
        if not ds.n_prims:
            return out
        for k, s in enumerate(ss.sensors):
            sl = ss.slices[k]
            dirs = np.cos(phi)[:, None] * s.e1[None, :] + np.sin(phi)[:, None] * s.e2[None, :]
            o = np.repeat(ss.world[sl] + float(self.r.pass_kernels.eps) * s.normal, CUT_RAYS, axis=0)
            d = np.tile(dirs, (sl.stop - sl.start, 1))
            h = intersect(ds, o, d, tmax=2.0 * ss.diag)
            t = np.where(h.hit, h.t, np.inf).reshape(-1, CUT_RAYS)
            out[sl] = t.min(axis=1)
        return out

    def initial_radius(self) -> np.ndarray:
        """(P,) initial radius per point (module docstring): per sensor, from its pilot density."""
        o, ss = self.r.options, self.sset
        P = ss.n_points
        spacing = np.array([max(s.spacing) for s in ss.sensors])
        if o.sensor_radius is not None:
            if o.sensor_radius > ss.diag:
                raise SensorError(f"render option sensor_radius = {o.sensor_radius!r}: must be at most the largest "
                                  f"sensor's diagonal ({ss.diag:.4g})")
            return np.full(P, float(o.sensor_radius))
        for k in self.kernels:
            k.place(float(spacing.mean()), float(spacing.mean()))
        self.r.group.photons(o.seed, 0)
        xs = np.concatenate([k.read_crossings() for k in self.kernels])
        self.pilot_crossings = len(xs)
        out = np.empty(P)
        for k, s in enumerate(ss.sensors):
            sl = ss.slices[k]
            lu, lv = s.size
            m = ss.margin[k]
            z = k * ss.sep
            n = int(np.sum(np.abs(xs[:, 2] - z) < 0.5 * ss.sep)) if len(xs) else 0
            hi = MAX_SPACINGS * spacing[k]
            if n == 0:
                out[sl] = spacing[k]
                continue
            r2 = o.radius_photons * (lu + 2 * m) * (lv + 2 * m) / (np.pi * n)
            pts = slice(sl.start, sl.start + s.n_grid)
            for _ in range(4):
                r2 = min(r2, hi * hi)
                full = np.full(P, r2)
                cnt = self.group_gather(full, full).count[pts].mean()
                if cnt <= 0:
                    break
                new = min(r2 * o.radius_photons / cnt, hi * hi)
                done = abs(np.sqrt(new / r2) - 1.0) < 0.1
                r2 = new
                if done:
                    break
            out[sl] = np.clip(np.sqrt(r2), 0.01 * spacing[k], hi)
        return out

    # --- one pass ---------------------------------------------------------------------------------
    def place(self):
        """Size the sensor grids' cells for this pass's radii."""
        r2, rl2 = self.progressive.radii()
        for k in self.kernels:
            k.place(float(np.sqrt(r2).mean()), float(np.sqrt(rl2).mean()))

    def group_gather(self, r2, rl2) -> GatherResult:
        g = [k.gather(r2, rl2) for k in self.kernels]
        if len(g) == 1:
            return g[0]
        return GatherResult(*(sum(getattr(x, f) for x in g) for f in ("flux", "count", "lap", "lap_k")))

    def gather(self) -> GatherResult:
        r2, rl2 = self.progressive.radii()
        return self.group_gather(r2, rl2)

    def update(self, g: GatherResult, pass_index: int, n_emitted: int):
        """Fold pass ``pass_index``'s gather (and its direct light) into the sums."""
        o = self.r.options
        P = self.sset.n_points
        r2, rl2 = self.progressive.radii()
        direct = self.direct.sample(o.seed, pass_index) if self.direct is not None else np.zeros((P, 3))
        ones = np.ones((P, 3))
        L = Progressive._per_pass(np.asarray(g.flux, np.float64), r2, direct)[:, 3]
        q = Progressive._per_pass(np.asarray(g.lap, np.float64), rl2 * rl2, None)[:, 3] * r2
        X = L - 0.5 * self.k2 * q                                # this pass's paired samples
        for k, sl in enumerate(self.sset.grid_slices):
            xb = float(X[sl].mean())
            self.avg_x[k] += xb
            self.avg_xx[k] += xb * xb
        self.progressive.update(ones, np.ones(P, bool), direct, g.flux, g.count, g.lap, n_emitted, lap_k=g.lap_k)
        self.last_crossed = sum(k.crossed for k in self.kernels)
        self.last_stored = sum(k.stored for k in self.kernels)

    @property
    def state(self) -> ProgressiveState:
        return self.progressive.state

    #: The per-pass sums beside the points' :class:`ProgressiveState` (per sensor: the grid mean's
    #: paired samples and their squares); a cluster block returns them with the state's sums.
    SUMS = ("avg_x", "avg_xx")

    def arrays(self) -> dict:
        """The whole state (a checkpoint's ``sensor__`` arrays; :meth:`load` reads them back)."""
        out = {f"p_{k}": v for k, v in self.state.arrays().items()}
        out.update(avg_x=self.avg_x, avg_xx=self.avg_xx, pilot_crossings=np.array(self.pilot_crossings))
        return out

    def initial_arrays(self) -> dict:
        """:meth:`arrays` before the first pass: the same radii and pilot, zero sums. Another process
        builds the same sensors from it without a pilot pass of its own (a cluster worker)."""
        st = self.state
        out = {f"p_{k}": v for k, v in ProgressiveState.new(st.r1_sq, st.rl1_sq).arrays().items()}
        out.update(avg_x=np.zeros_like(self.avg_x), avg_xx=np.zeros_like(self.avg_xx),
                   pilot_crossings=np.array(self.pilot_crossings))
        return out

    def load(self, state: dict) -> None:
        """Take the state :meth:`arrays` wrote (a checkpoint's, or :meth:`initial_arrays`)."""
        o, P = self.r.options, self.sset.n_points
        pstate = ProgressiveState.from_arrays({k[2:]: v for k, v in state.items() if k.startswith("p_")})
        if len(pstate.r1_sq) != P:
            raise SensorError(f"the checkpoint's sensor state has {len(pstate.r1_sq)} points, the scene's "
                              f"sensors {P}")
        self.progressive = Progressive(pstate, "global", o.alpha, o.alpha_laplacian)
        self.avg_x, self.avg_xx = np.array(state["avg_x"], float), np.array(state["avg_xx"], float)
        self.pilot_crossings = int(state.get("pilot_crossings", 1))

    def bind(self, renderer, state: dict | None = None) -> "SensorStats":
        """These sensors on ``renderer``, another :class:`~ppm_cl.render.Renderer` of the same scene and
        devices (a cluster host, :mod:`.cluster`): a shallow copy that reads ``renderer``'s options;
        its sums are this one's (taken over) or, with ``state`` (:meth:`arrays`), those."""
        out = copy.copy(self)
        out.r = renderer
        if state is not None:
            out.load(state)
        return out

    @property
    def dark(self) -> bool:
        """No light reaches any sensor point: no direct light, no crossing near a point in any pass,
        and none in the pilot (whatever the radius)."""
        st = self.state
        return not st.s_count.any() and not np.any(st.direct_sum) and self.pilot_crossings == 0

    pilot_crossings = 1

    # --- estimates --------------------------------------------------------------------------------
    def estimate(self, confidence: float | None = None, sensor: int | None = None) -> ErrorEstimate:
        """The luminance estimate of all points (or of one sensor's) at ``confidence``."""
        o = self.r.options
        sel = None if sensor is None else np.arange(self.sset.slices[sensor].start, self.sset.slices[sensor].stop)
        prog = self.progressive.view(sel, luminance_only=True)
        return estimate(prog, self.k2, o.confidence if confidence is None else confidence, o.samples,
                        self.r.photon_bound)

    def points(self, confidence: float | None = None, simultaneous: bool = False) -> PointTable:
        """Every point's results in its sensor's units; ``simultaneous``: the per-point bound at the
        level at which each sensor's points hold together (Sidak or Bonferroni over its points)."""
        o, ss = self.r.options, self.sset
        conf = o.confidence if confidence is None else confidence
        P = ss.n_points
        arrays = {k: np.zeros(P) for k in ("E", "bias", "noise", "bound", "direct", "photons", "floor")}
        curv, cut, struct = np.zeros(P, bool), np.zeros(P, bool), np.zeros(P, bool)
        rl = np.sqrt(self.progressive.radii()[1])
        i = max(self.state.passes, 1)
        for k, s in enumerate(ss.sensors):
            sl = ss.slices[k]
            c = simultaneous_level(conf, s.n_points, o.simultaneous) if simultaneous else conf
            est = self.estimate(c, k)
            sc = ss.scale[k]
            arrays["E"][sl] = est.radiance[:, -1] * sc
            arrays["bias"][sl] = est.bias[:, -1] * sc
            arrays["noise"][sl] = est.noise[:, -1] * sc
            arrays["bound"][sl] = est.bound[:, -1] * sc
            arrays["direct"][sl] = (self.state.direct_sum[sl] @ LUMA) / i * sc
            arrays["photons"][sl] = self.state.s_count[sl]
            m = np.abs(arrays["E"][sl][: s.n_grid]).mean() if s.n_grid else 1.0
            arrays["floor"][sl] = max(1e-3 * m, 1e-300)
            f = est.flagged()                              # test points: the raw curvature test
            if s.n_grid and est.curvature is not None:
                # on the grid, the image's neighbour filter and dilation, scaled to the Laplacian's
                # disc in point spacings: none on a grid coarser than the disc (an edge may then
                # touch one point only, and a neighbour one spacing away is outside the disc)
                k = float(rl[sl].mean()) / min(s.spacing)
                f[: s.n_grid] = _head(est, s.n_grid).flagged((s.ny, s.nx), min_neighbours=int(k >= 1),
                                                             dilate=int(round(k)) if k >= 1 else 0)
            curv[sl] = f
            cut[sl] = self.cut_distance[sl] < rl[sl]
            struct[sl] = est.structure()
        return PointTable(arrays["E"], arrays["bias"], arrays["noise"], arrays["bound"], arrays["direct"],
                          arrays["photons"], curv, cut, arrays["floor"], struct)

    def aggregates(self, pt: PointTable, sim: PointTable, relative: bool) -> dict:
        """mean / median / p95 / max of the per-point bound (and its bias and noise parts) over all
        points, and ``simultaneous``: the largest point bound at the simultaneous level over all
        points of all sensors (its bias and noise parts at that point)."""
        out = {}
        for which in ("bound", "bias", "noise"):
            v = pt.per_point(which, relative)
            if not np.all(np.isfinite(v)) or not len(v):
                out[which] = dict.fromkeys(("mean", "median", "p95", "max", "simultaneous"), float("nan"))
                continue
            med, p95 = percentiles(v, (50, 95))
            out[which] = {"mean": float(v.mean()), "median": float(med), "p95": float(p95), "max": float(v.max())}
        sb = sim.per_point("bound", relative)
        if len(sb) and np.all(np.isfinite(sb)):
            a = int(np.argmax(sb))
            out["bound"]["simultaneous"] = float(sb[a])
            out["bias"]["simultaneous"] = float(sim.per_point("bias", relative)[a])
            out["noise"]["simultaneous"] = float(sim.per_point("noise", relative)[a])
        else:
            for w in out:
                out[w]["simultaneous"] = float("nan")
        return out

    def simultaneous_points(self) -> PointTable:
        """The per-point bounds at the level at which *all* points of all sensors hold together."""
        o = self.r.options
        c = simultaneous_level(o.confidence, self.sset.n_points, o.simultaneous)
        return self.points(confidence=c)

    @property
    def record_level(self) -> float:
        """The per-point confidence of the simultaneous bound over every sensor point."""
        o = self.r.options
        return simultaneous_level(o.confidence, self.sset.n_points, o.simultaneous)

    def record(self) -> dict:
        """This pass's log entry (``rec["sensors"]``)."""
        o, st = self.r.options, self.state
        r2, rl2 = self.progressive.radii()
        if st.passes < 2:
            return {"points": self.sset.n_points, "crossings": self.last_crossed, "stored": self.last_stored}
        pt = self.points()
        sim = self.simultaneous_points()
        agg = self.aggregates(pt, sim, o.relative)
        per = {}
        for k, s in enumerate(self.sset.sensors):
            sl = self.sset.grid_slices[k]
            e = pt.E[sl]
            per[s.name] = {"E_avg": float(e.mean()), "E_min": float(e.min()), "E_max": float(e.max()),
                           "max_bound": float(pt.per_point("bound", o.relative)[sl].max()),
                           "unit": UNITS[s.quantity]}
        return {
            "points": self.sset.n_points, "crossings": self.last_crossed, "stored": self.last_stored,
            "lost": (self.last_crossed - self.last_stored) / max(self.last_crossed, 1),
            "mean_radius": float(np.sqrt(st.r_sq).mean()), "laplacian_radius": float(np.sqrt(rl2).mean()),
            "error": agg["bound"], "bias": agg["bias"], "noise": agg["noise"],
            "flagged": float(pt.flagged.mean()), "cut": float(pt.cut.mean()),
            "structure": float(pt.structure.mean()) if pt.structure is not None else 0.0,
            "confidence": o.confidence, "relative": o.relative, "simultaneous": o.simultaneous,
            "simultaneous_level": simultaneous_level(o.confidence, self.sset.n_points, o.simultaneous),
            "per_sensor": per,
        }

    # --- summaries ----------------------------------------------------------------------------------
    def summary(self, k: int) -> dict:
        """Sensor k's E_avg, E_min, E_max and U0 with intervals (module docstring), at the
        render's confidence, and its intensities at test points."""
        o, ss = self.r.options, self.sset
        s = ss.sensors[k]
        conf = o.confidence
        beta = 1.0 - conf
        i = self.state.passes
        sl = ss.slices[k]
        ng = s.n_grid
        sc = ss.scale[k]
        pt = self.points()
        E = pt.E[sl][:ng]
        out = {"name": s.name, "quantity": s.quantity, "unit": UNITS[s.quantity], "points": [s.nx, s.ny],
               "grid_rule": s.grid_rule, "spacing": list(s.spacing), "maintenance_factor": s.maintenance_factor,
               "confidence": conf, "passes": i, "photons": self.state.emitted,
               "simultaneous": o.simultaneous}
        if i < 2:
            return out
        # the average: its own paired per-pass samples
        def avg_interval(level):
            t = lazy.t_quantile(1.0 - (1.0 - level) / 2.0, i - 1)
            var = max(self.avg_xx[k] - self.avg_x[k] ** 2 / i, 0.0) / (i - 1)
            bias = float(pt.bias[sl][:ng].mean())
            half = abs(bias) + t * math.sqrt(var / i) * sc
            return bias, half
        e_avg = float(E.mean())
        b_avg, h_avg = avg_interval(conf)
        out["E_avg"] = {"value": e_avg, "low": max(e_avg - h_avg, 0.0), "high": e_avg + h_avg, "bias": b_avg,
                        "bound": h_avg}

        def extreme_interval(level, fn):
            sim = self.points(confidence=simultaneous_level(level, ng, o.simultaneous))
            lo = fn(sim.E[sl][:ng] - sim.bound[sl][:ng])
            hi = fn(sim.E[sl][:ng] + sim.bound[sl][:ng])
            return max(float(lo), 0.0), float(hi)          # E >= 0: the true value is never below 0
        lo, hi = extreme_interval(conf, np.min)
        out["E_min"] = {"value": float(E.min()), "low": lo, "high": hi, "at": int(np.argmin(E))}
        lo, hi = extreme_interval(conf, np.max)
        out["E_max"] = {"value": float(E.max()), "low": lo, "high": hi, "at": int(np.argmax(E))}
        half = 1.0 - beta / 2.0
        mlo, mhi = extreme_interval(half, np.min)
        _, h2 = avg_interval(half)
        alo, ahi = max(e_avg - h2, 0.0), e_avg + h2
        u0 = float(E.min() / e_avg) if e_avg > 0 else float("nan")
        out["U0"] = {"value": u0, "low": float(mlo / ahi) if ahi > 0 else float("nan"),
                     "high": float(mhi / alo) if alo > 0 else float("inf")}
        out["flagged"] = int(pt.flagged[sl][:ng].sum())
        out["cut"] = int(pt.cut[sl][:ng].sum())
        out["structure"] = int(pt.structure[sl][:ng].sum()) if pt.structure is not None else 0
        rel = pt.per_point("bound", True)[sl][:ng]
        sim_all = self.points(simultaneous=True)
        out["max_relative_bound"] = float(rel.max())
        out["mean_relative_bound"] = float(rel.mean())
        out["simultaneous_relative_bound"] = float(sim_all.per_point("bound", True)[sl][:ng].max())
        if s.test_points:
            d2 = s.distance ** 2
            iu = "cd" if s.quantity == "illuminance" else "W/sr"
            out["test_points"] = {
                name: {"E": float(pt.E[sl][ng + n]), "bound": float(pt.bound[sl][ng + n]),
                       "I": float(pt.E[sl][ng + n] * d2), "I_bound": float(pt.bound[sl][ng + n] * d2), "unit": iu,
                       "distance": s.distance, "flagged": bool(pt.flagged[sl][ng + n])}
                for n, name in enumerate(s.test_point_names)}
        return out


__all__ = ["SensorSet", "SensorKernels", "SensorStats", "SensorError", "simultaneous_level", "SIMULTANEOUS",
           "SENSOR_DIRECT", "PointTable"]

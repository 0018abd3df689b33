"""One progressive pass and its statistics: eye pass, photons, gather -> progressive sums -> bound.

:class:`Renderer` runs one pass at a time (:meth:`Renderer.step`; host scripts drive it
themselves) and holds the progressive state; :class:`PassGroup` splits each pass over one or
more OpenCL devices. Everything around the passes lives elsewhere: the option table in
:mod:`.options`, the run loop, signals, logs and outputs in :mod:`.run`, the image layers,
metadata and log records in :mod:`.outputs`, checkpoints in :mod:`.checkpoint`.
"""
from __future__ import annotations

import importlib
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import fields, replace
from functools import cached_property

import numpy as np

from . import smoothing
from .device import Device, open_devices
from .errors import PpmClError
from .estimate import ErrorEstimate, estimate
from .limits import check_resources
from .options import OptionError, RenderOptions, from_sources
from .passes import EyeResult, GatherResult, PassKernels
from .progressive import LUMA, Progressive, ProgressiveState, block_last_pass, schedule_factor
from .scene.buffers import DeviceScene
from .scene.format import load_scene
from .scene.types import Scene


#: The pilot pass traces at most this many photons (:meth:`Renderer.default_radius`), see there.
PILOT_PHOTONS = 50_000


def photon_shares(n: int, n_devices: int) -> list[int]:
    """Photons per device: an equal split, the remainder to the first devices."""
    base, extra = divmod(int(n), n_devices)
    return [base + (1 if i < extra else 0) for i in range(n_devices)]


class NonFiniteError(PpmClError, ArithmeticError):
    """A pass produced NaN or infinity: it is not folded into the statistics."""


def check_finite(pass_index: int, weight, direct, flux, count, lap, width: int) -> None:
    """Raise :class:`NonFiniteError` naming the quantity, the count and the first pixel when any
    per-pixel result of a pass is not finite (float32 overflow, a 0/0 in a kernel)."""
    for name, a in (("eye weight", weight), ("direct emission", direct), ("gathered flux", flux),
                    ("photon count", count), ("gathered Laplacian", lap)):
        bad = ~np.isfinite(a)
        if bad.any():
            rows = np.flatnonzero(bad.reshape(len(a), -1).any(axis=1))
            p = int(rows[0])
            raise NonFiniteError(f"pass {pass_index}: the {name} is not finite at {len(rows)} pixel(s), first at "
                                 f"(x, y) = ({p % width}, {p // width}): {np.asarray(a)[p].tolist()}")


class PassGroup:
    """One pass split between devices: device k traces its share of the photons with global photon
    indices from offset_k, so the union is the same photons whatever the split; every device
    traces the same eye rays and gathers its own photons, and the host adds the sums."""

    def __init__(self, devices: list[Device], scene: Scene, width: int, height: int, o: RenderOptions,
                 radiance_kernel: smoothing.Kernel, laplacian_kernel: smoothing.Kernel, sensor_set=None):
        self.devices, self.options = devices, o
        self.shares = photon_shares(o.photons_per_pass, len(devices))
        for dev, share in zip(devices, self.shares):      # before any buffer is allocated
            check_resources(dev, width, height, share, o.photon_slots, laplacian_every=o.laplacian_every, scene=scene)
        self.offsets = [int(x) for x in np.concatenate([[0], np.cumsum(self.shares)[:-1]])]
        self.kernels: list[PassKernels] = []
        for dev, share in zip(devices, self.shares):
            bvh = self.kernels[0].dscene.bvh if self.kernels else None      # built once, shared
            self.kernels.append(PassKernels(
                device=dev, scene=scene, width=width, height=height, photons_per_pass=share,
                radiance_kernel=radiance_kernel, laplacian_kernel=laplacian_kernel, photon_slots=o.photon_slots,
                eye_depth=o.eye_depth, photon_depth=o.photon_depth, laplacian_every=o.laplacian_every,
                laplacian=o.estimate_error, dscene=DeviceScene(dev, scene, bvh=bvh),
                sensor_set=sensor_set, sensor_slots=o.sensor_slots, surface_grids=not o.no_image,
                edge_rays=o.edge_rays if o.edge_rays_on else 0,
                emit_bins=o.guided_bins if o.guided_emission else 1))
        # concurrently only on distinct Device objects: each has its own queue and cl.Kernel objects
        # (Device.kernel caches them), and a kernel call sets its arguments and then enqueues, which
        # is not atomic across threads; the same device named twice runs its shares in turn
        distinct = len({id(d) for d in devices}) == len(devices)
        self._pool = ThreadPoolExecutor(len(self.kernels)) if len(self.kernels) > 1 and distinct else None

    def each(self, fn) -> list:
        """fn(index, kernels) on every device, concurrently when there are several distinct ones."""
        if self._pool is None:
            return [fn(i, k) for i, k in enumerate(self.kernels)]
        return list(self._pool.map(lambda ik: fn(*ik), enumerate(self.kernels)))

    def eye(self, seed: int, pass_index: int, jitter: int) -> EyeResult:
        return self.each(lambda i, k: k.eye(seed, pass_index, jitter))[0]    # the same on every device

    def photons(self, seed: int, pass_index: int, learn=None, reuse: bool = False, n_photons: int | None = None) -> int:
        """Trace pass ``pass_index``'s photons and build the grids; returns the photons stored.
        ``learn``: a ppm_cl.guided.GuidedEmission whose learning planes to fill (:meth:`learn_gather`);
        ``reuse``: re-key the photons instead where the devices still hold that pass
        (:meth:`PassKernels.photons`); ``n_photons``: trace only that many (at most
        ``photons_per_pass``: the pass's first paths, split over the devices as a pass is, each
        photon carrying 1/``n_photons`` of the power; the pilot, :data:`PILOT_PHOTONS`)."""
        n = self.options.photons_per_pass if n_photons is None else int(n_photons)
        if not 0 < n <= self.options.photons_per_pass:
            raise ValueError(f"n_photons = {n_photons!r}: must be 1 to photons_per_pass = {self.options.photons_per_pass}")
        shares = self.shares if n == self.options.photons_per_pass else photon_shares(n, len(self.kernels))
        offsets = [int(x) for x in np.concatenate([[0], np.cumsum(shares)[:-1]])]
        return sum(self.each(lambda i, k: k.photons(seed, pass_index, shares[i], offsets[i], n, learn, reuse)))

    def learn_gather(self, r2, n_groups: int) -> np.ndarray:
        """(P, n_groups) float64: the learning gather of the last pass, summed over devices."""
        return sum(np.asarray(x, np.float64) for x in self.each(lambda i, k: k.learn_gather(r2, n_groups)))

    def learn_bins(self, r2, factor, n_ids: int) -> np.ndarray:
        """(n_ids,) float64: the direction bins' learning gather of the last pass, summed over devices."""
        return sum(self.each(lambda i, k: k.learn_bins(r2, factor, n_ids)))

    def cell_counts(self) -> np.ndarray:
        """(ids,) int64: the last learning pass's stored photons per (light, cell) id, summed over devices."""
        return sum(self.each(lambda i, k: k.cell_counts()))

    def set_bins(self, cdf, weight) -> None:
        """The next passes' per-light direction-cell CDFs and weights on every device (guided_bins)."""
        for k in self.kernels:
            k.set_bins(cdf, weight)

    def set_edge_pixels(self, mask) -> None:
        """The pixels that get edge rays in the next passes' eye pass (ppm_cl/footprint.py)."""
        for k in self.kernels:
            k.set_edge_pixels(mask)

    def set_emission(self, cdf, weight) -> None:
        """The next passes' selection CDF and photon weights on every device (guided emission)."""
        for k in self.kernels:
            k.dscene.set_emission(cdf, weight)

    def place_grids(self, r2, rl2, valid):
        """Size the grids' cells for this pass's radii (before its photons are traced)."""
        for k in self.kernels:
            k.set_grid(r2, rl2, valid)

    def gather(self, r2, rl2, read: bool = True) -> GatherResult | None:
        """The gather on every device, summed; ``read`` False (one device, whose buffers the device
        sums read): nothing is read back, and None is returned."""
        g = self.each(lambda i, k: k.gather(r2, rl2, read=read))
        if not read:
            return None
        return g[0] if len(g) == 1 else GatherResult(*(sum(getattr(x, f.name) for x in g) for f in fields(GatherResult)))

    def stage_times(self) -> dict:
        """Seconds per stage so far, summed over devices."""
        out: dict = {}
        for k in self.kernels:
            for name, v in k.times.as_dict().items():
                out[name] = out.get(name, 0.0) + v
        return out

    @property
    def stored(self) -> int:
        return int(sum(k.times.stored for k in self.kernels))


class Renderer:
    """A scene, its devices and its progressive statistics, one pass at a time.

    ``Renderer(scene, options=None, device=None, **options)``: ``scene`` a path or a
    :class:`Scene`; options from the scene file's ``[render]`` table, then ``options`` (a
    :class:`RenderOptions`) or keywords (unknown names are errors)."""

    def __init__(self, scene: Scene | str | os.PathLike, options: RenderOptions | None = None,
                 device: Device | str | list | None = None, state: ProgressiveState | None = None,
                 sensor_state: dict | None = None, guided_state: dict | None = None, pending_sums: dict | None = None,
                 **kw):
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene)
        if options is None:
            o = from_sources(self.scene.render_settings, self.scene.path, **kw)
        else:
            o = options.replace(**kw) if kw else options.validate()
        #: the options left 'auto' (a cluster may still turn off what they turned on before any block
        #: has used it: ppm_cl.cluster.ClusterRenderer.attach)
        self.auto_options = o.auto_names()
        o = self.options = o.resolved()
        if o.resolution is not None:
            self.scene.camera.width, self.scene.camera.height = o.resolution
        self.width, self.height = self.scene.camera.width, self.scene.camera.height
        self.sensor_set = self._sensor_set(o)
        if o.no_image:              # no eye pass: a 1-pixel image that never has a hitpoint keeps the counters
            self.width = self.height = 1
        outside = [pt for pt in (o.probes or ()) if not (pt[0] < self.width and pt[1] < self.height)]
        if outside:
            raise OptionError(f"render option probes = {outside}: outside the {self.width}x{self.height} image")
        if state is not None and len(state.r1_sq) != self.width * self.height:
            raise OptionError(f"the progressive state has {len(state.r1_sq)} pixels, the image "
                              f"{self.width}x{self.height} = {self.width * self.height}")
        self.devices = [device] if isinstance(device, Device) else \
            list(device) if isinstance(device, (list, tuple)) else open_devices(device)
        self.device = self.devices[0]
        self.radiance_kernel = smoothing.get_kernel(o.radiance_kernel)
        self.laplacian_kernel = smoothing.get_kernel(o.laplacian_kernel, for_laplacian=True)
        self.group = PassGroup(self.devices, self.scene, self.width, self.height, o,
                               self.radiance_kernel, self.laplacian_kernel, sensor_set=self.sensor_set)
        self.direct_light = self._direct_light(o)       # before the pilot passes: they store what passes store
        if state is None:
            if o.radius is not None:
                self.check_radius(o.radius)
            if o.no_image:
                lo, hi = self.scene.bounds()
                r1 = o.radius if o.radius is not None else 0.01 * float(np.linalg.norm(hi - lo)) or 1.0
            else:
                r1 = o.radius if o.radius is not None else self.default_radius()
            r1_sq = np.full(self.width * self.height, r1 * r1)
            state = ProgressiveState.new(r1_sq, r1_sq * o.laplacian_radius_scale ** 2)
        adapt = None
        if o.adaptive_radius:
            from .adaptive import RadiusAdaptation
            # its footprint (an eye pass at the pixel centres) comes before the first block's last
            # pass (run_pass): a render that ends sooner, the 1-pass first image, never traces it
            adapt = RadiusAdaptation(self.radiance_kernel.k2, o.block_passes, o.alpha, shape=(self.height, self.width),
                                     dilate=self.flag_dilation)
        sums = None
        #: whether the device sums compose the pass's direct term themselves (sppm, no light the host
        #: evaluates): no image-sized array leaves the device for them then
        self._device_direct = False
        if o.device_sums and len(self.devices) == 1:
            from .device_sums import DeviceSums, unit
            dl = self.direct_light
            self._device_direct = o.mode == "sppm" and (dl is None or not dl.host_sources)
            sums = DeviceSums(self.pass_kernels, unit(state.r1_sq), o.block_passes, light=dl is not None)
        elif o.device_sums:         # the devices' gathers are added on the host: so are the sums
            o = self.options = o.replace(device_sums=False)
        self.progressive = Progressive(state, o.radius_schedule, o.alpha, o.alpha_laplacian, adapt,
                                       device_sums=sums, pending=pending_sums)
        if o.edge_rays_on and state.edge.any():     # a resumed render: the current block's marks
            self.group.set_edge_pixels(state.edge > 0)
        self.guided = None
        if o.guided_emission:               # ppm_cl/guided.py: after the pilot passes, which emit by power
            from .guided import GuidedEmission
            self.guided = GuidedEmission(self.scene, o.guided_floor, o.block_passes, o.relative, guided_state,
                                         bins=o.guided_bins, cost=o.guided_cost)
            self.group.set_emission(*self.guided.tables())
            if self.guided.bins > 1:
                self.group.set_bins(*self.guided.bin_tables())
        self.sensors = None
        if self.sensor_set is not None:       # ppm_cl/sensors.py: points, direct light, radii, sums
            from .sensors import SensorStats
            self.sensors = SensorStats(self, sensor_state)
        if o.estimate_error and o.pass_cap >= 2:
            # the bound from pass 2 on needs scipy.special (ppm_cl/lazy.py, ~0.25 s to import): here,
            # so that no pass's time (and no --max-time budget) includes the import; a 1-pass render skips it
            importlib.import_module("scipy.special")
        self.elapsed = 0.0
        self._eye: EyeResult | None = None
        self.log: list[dict] = []

    def _direct_light(self, o: RenderOptions):
        """``direct_light = "rays"``: the :class:`~ppm_cl.direct.DirectLight` of the image's
        hitpoints, with every device's photons told not to store a first diffuse hit straight from
        a light it computes (``DeviceScene.set_shadowed``); None otherwise (and without an image)."""
        if o.direct_light != "rays" or o.no_image:
            return None
        from .constants import SHADOW_SURFACES
        from .direct import DirectLight
        pk = self.pass_kernels
        dl = DirectLight(self.scene, pk.dscene, None, None, float(pk.eps), o.direct_area_samples)
        rows = dl.shadowed_rows()
        for k in self.group.kernels:
            k.read_hitpoints = bool(dl.host_sources)     # the host-evaluated lights need the points
            k.dscene.set_shadowed(rows, SHADOW_SURFACES)
        self._direct_cache = None
        return dl

    def direct_term(self, eye: EyeResult, pass_index: int, new_hitpoints: bool = True) -> np.ndarray:
        """The per-pass ``direct`` term of the image: the emission the eye pass saw, plus with
        ``direct_light = "rays"`` the direct radiance ``W E`` at the diffuse hitpoints (W the eye
        weight, E the irradiance of :meth:`DirectLight.image` at the eye pass's device buffers:
        exact for point-like lights, sampled for area lights with pass ``pass_index``'s random
        numbers), float64. The exact part is kept while the hitpoints stay (``mode = "ppm"``:
        ``new_hitpoints`` False), whose buffers then still hold them for the area samples."""
        dl = self.direct_light
        if dl is None:
            return eye.direct
        from .passes import clock
        t0 = clock()
        pk = self.pass_kernels               # its hitpoint buffers hold these points: the shadow rays start there
        dev_pts, P, seed = (pk.hp_pos, pk.hp_nrm), len(eye.weight), self.options.seed
        w = eye.weight.astype(np.float64)                # 0 where there is no hitpoint
        if new_hitpoints or self._direct_cache is None:
            host_pts = (eye.position.astype(np.float64), eye.normal.astype(np.float64)) if dl.host_sources else None
            if self.options.mode == "sppm":              # new hitpoints every pass: one launch for all of it
                out = eye.direct + w * dl.image(dev_pts, P, seed, pass_index, host_points=host_pts)
                self.pass_kernels.times.add("direct", t0)
                return out
            self._direct_cache = w * dl.image(dev_pts, P, seed, pass_index, area=False, host_points=host_pts)
        out = eye.direct + self._direct_cache
        if dl.has_area:
            out += w * dl.image(dev_pts, P, seed, pass_index, points=False)
        self.pass_kernels.times.add("direct", t0)
        return out

    def _sensor_set(self, o: RenderOptions):
        """The scene's sensors (None without), after checking the options that need them."""
        from .options import SENSOR_TARGET
        if not self.scene.sensors:
            if o.no_image or o.target == SENSOR_TARGET:
                why = "image = false (--no-image)" if o.no_image else f"target = {SENSOR_TARGET!r}"
                raise OptionError(f"render option {why}: the scene {self.scene.path} has no [[sensors]]")
            return None
        from .sensors import SensorSet
        return SensorSet(self.scene.sensors)

    @property
    def pass_kernels(self) -> PassKernels:
        """The first device's kernels and buffers (tests and benchmarks read them)."""
        return self.group.kernels[0]

    @property
    def state(self) -> ProgressiveState:
        return self.progressive.state

    def check_radius(self, radius: float):
        """A radius from 1e-6 to 10 scene diagonals: below, float32 positions cannot resolve it
        (and no photon is ever found); above, every photon lands in every disc and R^4 overflows."""
        lo, hi = self.scene.bounds()
        diag = float(np.linalg.norm(hi - lo)) or 1.0
        if not 1e-6 * diag <= radius <= 10.0 * diag:
            raise OptionError(f"render option radius = {radius!r}: must be between {1e-6 * diag:.3g} and "
                              f"{10 * diag:.3g} (1e-6 to 10 times the scene's diagonal {diag:.3g})")

    @property
    def pilot_photons(self) -> int:
        """The photons of the pilot pass: ``photons_per_pass``, at most :data:`PILOT_PHOTONS`; all of
        them with ``direct_light = "rays"``, whose pilot averages over the hitpoints that see a photon
        (:meth:`pilot_count`), a mean that a scaled subset does not keep: measured with 50k of 200k,
        -1.5 % on fail-caustic's radius (3 seeds, 0.0558 -> 0.0550) and -20 % on fail-tiny-light's,
        against at most 0.3 % (within the seeds' spread) on the same scenes with direct photons."""
        if self.direct_light is not None:
            return self.options.photons_per_pass
        return min(self.options.photons_per_pass, PILOT_PHOTONS)

    def scene_radius_sq(self, n_photons: int | None = None) -> float | None:
        """R^2 = k A / (pi n): the radius at which a disc holds k = ``radius_photons`` photons of one
        pass on average over the whole diffuse area A, from the n photons per pass that a pilot
        photon pass (pass index 0, which no render pass uses) stores: it traces the pass's first
        ``n_photons`` paths (default :attr:`pilot_photons`), and their stored count times
        ``photons_per_pass / n_photons`` is n. None when it stores none."""
        m = self.pilot_photons if n_photons is None else int(n_photons)
        stored = self.group.photons(self.options.seed, 0, n_photons=m)
        area = self.scene.diffuse_area()
        return None if stored == 0 or area <= 0 else \
            self.options.radius_photons * area / (np.pi * stored * (self.options.photons_per_pass / m))

    def pilot_count(self, r2: float, n_photons: int | None = None) -> float:
        """The mean photon count of one pass within radius sqrt(r2) of the pixel-centre hitpoints,
        from the pilot pass of ``n_photons`` paths (default :attr:`pilot_photons`; its counts times
        ``photons_per_pass / n_photons``), 0 where the camera sees no diffuse surface; with
        ``direct_light = "rays"``, of the hitpoints that see at least one pilot photon (0 where
        none does)."""
        o, g = self.options, self.group
        m = self.pilot_photons if n_photons is None else int(n_photons)
        eye = g.eye(o.seed, 0, jitter=0)
        if not eye.valid.any():
            return 0.0
        disc = np.full(self.width * self.height, r2)
        g.place_grids(disc, disc, eye.valid)
        g.photons(o.seed, 0, reuse=True, n_photons=m)   # pass 0 is usually in the buffers already: re-keyed
        count = g.gather(disc, disc).count[eye.valid] * (o.photons_per_pass / m)
        if self.direct_light is not None:
            # direct light by rays: only light that bounced is stored, and a hitpoint may rightly see
            # none (a caustic is all fail-caustic stores); the radius is for where photons are
            count = count[count > 0]
            if not len(count):
                return 0.0
        return float(count.mean())

    def default_radius(self, iterations: int = 4) -> float:
        """The radius at which a disc holds ``radius_photons`` photons of one pass on average,
        *where the camera looks*: R^2 = k / (pi rho), with rho the photon density of one pass at
        the pixel-centre hitpoints (:meth:`pilot_count` at a trial radius), refined by fixed-point
        iteration (R^2 <- k R^2 / n, n the mean count per disc; up to ``iterations`` pilot passes,
        until R changes by less than 10 %). The trial radius is the whole scene's average
        (:meth:`scene_radius_sq`): a large unseen ground, or a stage seen through a door, no
        longer sets the radius (scenes/fail-big-ground.toml: 4.4 cm instead of 7 m). It never
        exceeds that average either: where what is seen is dim (the outside of a lit box, a
        shadow) a larger disc would only leak light across edges. It follows the photon count and
        the scale of what is seen, so one default fits every scene; where no hitpoint sees a photon
        the trial radius stays.

        The pilot traces at most :data:`PILOT_PHOTONS` = 50k paths (:attr:`pilot_photons`), the
        first of pass 0's, and scales its counts to a pass's ``photons_per_pass``: the density is
        what is estimated, and its accuracy is set by the photons counted, not by the pass size.
        Measured (5 seeds each; 512x384 smallppm and 256x192 cornell-caustics, 200k photons per
        pass): the radius's seed-to-seed spread is 0.17 % and 0.24 % with 50k pilot photons
        against 0.09 % and 0.15 % with all 200k (25k: 0.20 %, 0.38 %), its mean the same to
        0.05 % (1.0876 vs 1.0881; 0.02238 vs 0.02237), all far inside the iteration's own 10 %
        tolerance; the pilot takes 0.13 s instead of 0.33 s on smallppm (docs/performance.md,
        start-up); on fail-caustic, fail-tiny-light and doorway the means moved by at most 0.3 %,
        within the seeds' spread. Up to 50k photons per pass the pilot is the whole pass 0, as
        before, and always with ``direct_light = "rays"`` (:attr:`pilot_photons`)."""
        r2_scene = self.scene_radius_sq()
        if r2_scene is None:
            lo, hi = self.scene.bounds()
            return 0.01 * float(np.linalg.norm(hi - lo)) or 1.0
        r2 = r2_scene
        for _ in range(iterations):
            n = self.pilot_count(r2)
            if n <= 0:
                break
            new = min(r2 * self.options.radius_photons / n, r2_scene)
            done = abs(np.sqrt(new / r2) - 1.0) < 0.1
            r2 = new
            if done:
                break
        return float(np.sqrt(r2))

    @cached_property
    def pilot_dark(self) -> bool:
        """No photon of the pilot pass lies within the scene-average radius of any pixel-centre
        hitpoint (or the pilot stores none): what the camera sees gets no light, whatever the
        render's own radius (a tiny user radius finds no photon in lit scenes too). A pilot of
        fewer photons than a pass (:attr:`pilot_photons`) that finds none is checked again with
        the whole pass 0, so that "dark" means what it did with a full pilot: no photon of a
        whole pass (dark scenes pay that trace; lit ones stop at the first)."""
        for m in dict.fromkeys((self.pilot_photons, self.options.photons_per_pass)):
            r2 = self.scene_radius_sq(m)
            if r2 is not None and self.pilot_count(r2, m) > 0:
                return False
        return True

    # one pass ---------------------------------------------------------------------------
    def run_pass(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Pass ``passes + 1`` (eye, photons, grid, gather, sensors) folded into the progressive
        sums, with no estimate and no record (a cluster worker runs blocks of these:
        :mod:`.cluster`). Returns the pass's radii and the host seconds of the update."""
        o, st = self.options, self.state
        j = st.passes + 1
        adapt = self.progressive.adapt
        if adapt is not None and adapt.footprint is None and not o.no_image and adapt.block_end(j):
            # the adaptive radius' pixel footprint, first needed at this pass's end: traced before
            # this pass's eye rays, whose hitpoints the rest of the pass reads on the device
            self.progressive.adapt = replace(adapt, footprint=self.centre_footprint())
        new_eye = True
        if o.no_image:                          # sensors only: no eye pass, no image gather
            P = self.width * self.height
            self._eye = EyeResult(np.zeros((P, 3), np.float32), np.zeros(P, bool), np.zeros((P, 3), np.float32))
        elif o.mode == "sppm" or self._eye is None:
            # ppm: the fixed hitpoints come from pass 0's random numbers, so a resume recomputes them
            jitter = 0 if o.mode != "sppm" else (2 if o.pixel_sampling == "sobol" else 1)
            self._eye = self.group.eye(o.seed, j if o.mode == "sppm" else 0, jitter=jitter)
        else:
            new_eye = False
        eye = self._eye
        ds = self.progressive.device_sums
        if ds is not None and self._device_direct:       # composed on the device (cl/sums.cl)
            direct = None
            if self.direct_light is not None:
                from .passes import clock
                t0, pk = clock(), self.pass_kernels
                self.direct_light.kernel_irradiance((pk.hp_pos, pk.hp_nrm), len(eye.weight), o.seed, j, out=ds.direct_buf)
                # no wait here: the kernels overlap the host's grid placement (a wait cost 4-9 % of a
                # pass); their time shows in the next stage that waits, the photon trace's
                pk.times.add("direct", t0)
        else:
            direct = self.direct_term(eye, j, new_eye)
        r2, rl2 = self.progressive.radii()
        if not o.no_image:
            self.group.place_grids(r2, rl2, eye.valid)
        if self.sensors is not None:
            self.sensors.place()
        learn = self.guided if self.guided is not None and self.guided.learns_after(j) else None
        self.group.photons(o.seed, j, learn)
        if o.no_image:
            z = np.zeros_like(eye.weight)
            g = GatherResult(z, np.zeros(len(z), np.float32), z, np.zeros(len(z), np.float32))
        elif ds is not None:
            g = self.group.gather(r2, rl2, read=False)          # the sums read it on the device
            mode = ds.set_direct(direct)
            if not ds.finite(mode):                              # name what is not: the host's copies
                g = self.group.kernels[0].read_gather()
                check_finite(j, eye.weight, self.direct_term(eye, j, new_eye) if direct is None else direct,
                             g.flux, g.count, g.lap, width=self.width)
        else:
            g = self.group.gather(r2, rl2)
        if ds is None:
            check_finite(j, eye.weight, direct, g.flux, g.count, g.lap, width=self.width)
        sg = None
        if self.sensors is not None:
            sg = self.sensors.gather()
            check_finite(j, np.ones_like(sg.flux), np.zeros_like(sg.flux), sg.flux, sg.count, sg.lap,
                         width=self.sensor_set.n_points)
        t1 = time.perf_counter()
        # no lap_k: the two-radius check adds nothing to the image's flags (docs/error-framework.md)
        if ds is not None:                               # the same sums, from this pass's device buffers
            self.progressive.update_on_device(mode, o.photons_per_pass, with_lap=o.estimate_error)
        else:
            self.progressive.update(eye.weight, eye.valid, direct, g.flux, g.count,
                                    g.lap if o.estimate_error else None, o.photons_per_pass, emission=eye.direct)
        if sg is not None:
            self.sensors.update(sg, j, o.photons_per_pass)
        if o.edge_rays_on and block_last_pass(j, o.block_passes) == j:     # the next block's edge-ray pixels
            from .footprint import edge_pixels
            st = self.state                  # after this pass
            st.edge = edge_pixels(st).astype(np.float64)
            self.group.set_edge_pixels(st.edge > 0)
        if learn is not None:               # the next block's light selection, from this pass's photons
            g = self.guided
            # guided_cost: this pass's stored photons per (light, cell), of its photons_per_pass emitted
            cost = dict(stored=self.group.cell_counts(), n_photons=o.photons_per_pass) if g.cost else {}
            if g.bins > 1:                  # per (light, direction cell): one learning gather
                factor = g.pixel_factors(eye.weight @ LUMA, r2, self.progressive.radiance()[:, -1])
                g.learn(self.group.learn_bins(r2, factor, g.n_groups * g.n_cells), **cost)
                self.group.set_bins(*g.bin_tables())
            else:
                s = g.second_moments(self.group.learn_gather(r2, g.n_groups), eye.weight @ LUMA, r2,
                                     self.progressive.radiance()[:, -1])
                g.learn(s, **cost)
            self.group.set_emission(*g.tables())
        if o.mode == "sppm":
            self._eye = None                 # traced again next pass (ppm keeps its fixed hitpoints)
        return r2, rl2, time.perf_counter() - t1

    def step(self, record: bool | None = None) -> dict:
        """Run one pass (:meth:`run_pass`) and return its log record. The full record (the error
        estimate and the image's aggregates, what the stop rules read) is computed when
        ``record`` is True, or, with ``record`` None, when the ``record_spacing`` schedule has it
        (:meth:`record_due`); otherwise the record is short (pass, photons, time, stage times and
        ``"estimate_skipped": True``) and :meth:`complete_record` can fill it in later."""
        from .outputs import pass_record
        t0 = time.perf_counter()
        r2, rl2, t_update = self.run_pass()
        self._pass_radii = (r2, rl2)
        if record is None:
            record = self.record_due(self.state.passes)
        t1 = time.perf_counter()
        est, srec = self.pass_estimates() if record else (None, None)
        t2 = time.perf_counter()
        self.elapsed += t2 - t0
        rec = pass_record(self, est, r2, rl2, host=t_update + t2 - t1)
        if srec is not None:
            rec["sensors"] = srec
        if not record and self.estimates:
            rec["estimate_skipped"] = True
        self.log.append(rec)
        return rec

    @property
    def estimates(self) -> bool:
        """Whether a full record holds an error estimate (the image's or the sensors')."""
        o = self.options
        return o.estimate_error and (not o.no_image or self.sensors is not None)

    def record_due(self, j: int) -> bool:
        """Whether pass ``j``'s full record is computed: on the ``record_spacing`` schedule
        (:class:`ppm_cl.termination.RecordSchedule`), and always at the pass cap."""
        share = self.options.record_share
        sched = getattr(self, "_record_schedule", None)
        if sched is None or sched.spacing != share:
            from .termination import RecordSchedule
            sched = self._record_schedule = RecordSchedule(share)
        return j >= self.options.pass_cap or sched.due(j)

    def complete_record(self) -> dict:
        """The last pass's full record in place of its short one (``"estimate_skipped"``), from the
        state, which is still that pass's: the run loop calls it where a render ends, or writes a
        checkpoint, at a pass whose record the schedule skipped. Its time and host seconds include
        the estimate. Returns the last record (unchanged if it was full)."""
        from .outputs import pass_record
        if not self.log or not self.log[-1].get("estimate_skipped"):
            return self.log[-1] if self.log else {}
        short = self.log[-1]
        t0 = time.perf_counter()
        est, srec = self.pass_estimates()
        dt = time.perf_counter() - t0
        self.elapsed += dt
        r2, rl2 = self._pass_radii
        rec = pass_record(self, est, r2, rl2, host=short["stage_seconds"]["host"] + dt)
        if srec is not None:
            rec["sensors"] = srec
        self.log[-1] = rec
        return rec

    def pass_estimates(self) -> tuple[ErrorEstimate | None, dict | None]:
        """What a pass's (or a cluster block's) record holds of the sums so far: the image's estimate
        (None without the image or with ``estimate_error`` off) and the sensors' record (None without
        sensors or with ``estimate_error`` off)."""
        o = self.options
        est = self.estimate(luminance_only=(o.channel == "luminance")) if o.estimate_error and not o.no_image else None
        srec = self.sensors.record() if self.sensors is not None and o.estimate_error else None
        return est, srec

    #: Whether each :meth:`step` merges a block of passes run elsewhere (a cluster render, :mod:`.cluster`).
    block_steps = False

    def cluster_info(self) -> dict | None:
        """A cluster render's workers and merged blocks (:mod:`.cluster` overrides it); None here."""
        return None

    def end(self) -> None:
        """The run loop is over (called by :func:`ppm_cl.run.loop`): nothing to release for one
        process; a cluster render cancels its blocks in flight (:mod:`.cluster`)."""

    # the statistics ----------------------------------------------------------------------
    def estimate(self, pixels=None, luminance_only: bool = False) -> ErrorEstimate:
        """The error estimate now, for all pixels (or some) and channels (or luminance only)."""
        prog = self.progressive
        if pixels is not None or luminance_only:
            prog = prog.view(pixels, luminance_only)
        return estimate(prog, self.radiance_kernel.k2, self.options.confidence, self.options.samples,
                        self.photon_bound)

    @property
    def photon_bound(self) -> float:
        """K(0) times the largest flux (scalar) one photon of a pass carries: each carries the
        total scalar power over the photons of its pass; RR and glass only lower it, except
        colour-normalised Russian roulette, which can raise a channel by 1/max(albedo)."""
        w = self.guided.max_weight if self.guided is not None else 1.0     # guided: P_g / Q_g <= 1 / floor
        return float(self.radiance_kernel.coeffs[0] * self.pass_kernels.total_scalar_power * w
                     / self.options.photons_per_pass)

    def current_error(self, est: ErrorEstimate) -> float:
        """The image aggregate the error target compares with (``metric`` of the per-pixel bound)."""
        o = self.options
        return est.summary("bound", o.channel, o.relative)[o.metric]

    def image(self, est: ErrorEstimate | None = None) -> np.ndarray:
        """(H, W, 3) float32 linear RGB."""
        est = est or self.estimate()
        return est.radiance[:, :3].reshape(self.height, self.width, 3).astype(np.float32)

    def flagged(self, est: ErrorEstimate) -> np.ndarray:
        """The flag mask with the image's shape: neighbour filter, and a dilation of about the
        Laplacian radius in pixels (1 pixel at 64 px across, so it scales with the resolution)."""
        return est.flagged((self.height, self.width), dilate=self.flag_dilation)

    def centre_footprint(self) -> np.ndarray:
        """(P,) the world length of each pixel at its pixel-centre hitpoint (pass 0's unjittered eye
        rays, as the pilot's: the same on a resumed render), for the adaptive radius' limit that
        keeps grown discs clear of the flagged pixels (ppm_cl.adaptive.pixel_footprint)."""
        from .adaptive import pixel_footprint
        kernels = self.group.kernels
        was = [k.read_hitpoints for k in kernels]
        for k in kernels:
            k.read_hitpoints = True
        try:
            eye = self.group.eye(self.options.seed, 0, jitter=0)
        finally:
            for k, w in zip(kernels, was):
                k.read_hitpoints = w
        return pixel_footprint(eye.position, eye.valid, (self.height, self.width))

    @property
    def flag_dilation(self) -> int:
        """About the Laplacian radius in pixels: 1 pixel at 64 px across, scaling with the resolution."""
        return max(1, round(min(self.width, self.height) / 64))


__all__ = ["RenderOptions", "Renderer", "PassGroup", "photon_shares", "schedule_factor"]

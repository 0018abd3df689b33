"""The render loop: passes -> statistics -> bound -> stop, with checkpoints.

:class:`Renderer` drives one pass at a time (host scripts can call :meth:`Renderer.step`
themselves); :meth:`Renderer.run` loops until a cap (passes, time) or the error target is met,
or a SIGINT/SIGTERM arrives, and :func:`render` is the one-call API. A checkpoint holds the full
progressive state, so a resumed render continues bit-identically on the same device.
"""
from __future__ import annotations

import json
import math
import os
import signal
import time
import zipfile
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from . import __version__, smoothing
from .device import Device, open_devices
from .limits import ResourceError, check_resources
from .estimate import CHANNELS, METRICS, SAMPLES, ErrorEstimate, estimate
from .passes import GatherResult, PassKernels
from .scene.buffers import DeviceScene
from .progressive import Progressive, ProgressiveState, schedule_factor
from .scene.format import SceneError, load_scene
from .scene.types import Scene

MODES = ("ppm", "sppm")


@dataclass
class RenderOptions:
    passes: int | None = None           # cap on passes; None: 64, or no cap with an error target
    photons_per_pass: int = 200_000
    max_time: float | None = None       # seconds, cap
    resolution: tuple[int, int] | None = None   # overrides the scene's camera
    mode: str = "sppm"                  # ppm: fixed hitpoints; sppm: new jittered eye ray each pass
    radius_schedule: str = "pppm"       # pppm (global, independent passes) | ppm (Hachisuka 2008)
    alpha: float = 2.0 / 3.0
    alpha_laplacian: float = 0.8
    kernel: str = "biweight"            # radiance kernel
    laplacian_kernel: str = "biweight"  # must be smooth at the rim
    radius: float | None = None         # initial radius, scene units; default from radius_photons
    radius_photons: float = 32.0        # default radius: this many photons per disc per pass on average
    laplacian_radius_scale: float = 3.0 # initial Laplacian radius / initial radius (calibrated: docs/validation.md)
    laplacian_every: int = 8            # the Laplacian uses the photons of one path in this many
    estimate_error: bool = True         # False: plain PPM, no Laplacian and no bound (a baseline)
    samples: str = "paired"             # bias-corrected samples for the variance: paired | pooled
    seed: int = 1
    confidence: float = 0.9
    error: float | None = None          # target; None: no automatic termination
    relative: bool = False
    metric: str = "mean"
    channel: str = "luminance"
    min_passes: int = 4                 # no termination before this many passes
    photon_slots: int = 12               # diffuse hits stored per path (6 lost 2 % of a Cornell box, 12 ~0.06 %)
    eye_depth: int = 16
    photon_depth: int = 32               # bounces per photon path, specular included
    probes: list | None = None          # [(x, y), ...] pixels logged every pass

    @property
    def pass_cap(self) -> float:
        """``passes``, or 64 without an error target; with a target only ``max_time`` or an
        explicit ``passes`` caps the render."""
        if self.passes is not None:
            return self.passes
        return math.inf if self.error is not None else 64

    def validate(self):
        def bad(name, why):
            raise ValueError(f"render option {name} = {getattr(self, name)!r}: {why}")
        if self.passes is not None and self.passes < 1:
            bad("passes", "must be >= 1")
        if self.photons_per_pass < 1:
            bad("photons_per_pass", "must be >= 1")
        if self.mode not in MODES:
            bad("mode", f"choose one of {MODES}")
        if self.metric not in METRICS:
            bad("metric", f"choose one of {METRICS}")
        if self.samples not in SAMPLES:
            bad("samples", f"choose one of {SAMPLES}")
        if self.channel not in CHANNELS:
            bad("channel", f"choose one of {CHANNELS}")
        if self.error is not None and not (self.error > 0 and math.isfinite(self.error)):
            bad("error", "must be a finite number > 0")
        if self.error is not None and not self.estimate_error:
            bad("error", "a target needs the error estimate (estimate_error = True)")
        if self.radius is not None and not (self.radius > 0 and math.isfinite(self.radius)):
            bad("radius", "must be a finite number > 0")
        if not 0 < self.confidence < 1:
            bad("confidence", "must be in (0, 1)")
        if not (isinstance(self.seed, (int, np.integer)) and 0 <= self.seed < 2**32):
            bad("seed", "must be an integer in [0, 2**32 - 1] (the kernels' RNG key is 32-bit)")
        if self.min_passes < 0:
            bad("min_passes", "must be >= 0")
        if self.max_time is not None and not self.max_time > 0:
            bad("max_time", "must be > 0 seconds")
        smoothing.get_kernel(self.kernel)
        smoothing.get_kernel(self.laplacian_kernel, for_laplacian=True)
        return self


@dataclass
class RenderResult:
    image: np.ndarray            # (H, W, 3) linear RGB
    estimate: ErrorEstimate
    log: list
    stop_reason: str
    passes: int
    photons: int
    seconds: float
    info: dict = field(default_factory=dict)


class Renderer:
    def __init__(self, scene: Scene | str | os.PathLike, options: RenderOptions | None = None,
                 device: Device | str | None = None, state: ProgressiveState | None = None, **kw):
        self.options = (options or RenderOptions())
        for k, v in kw.items():
            if not hasattr(self.options, k):
                raise TypeError(f"unknown render option {k!r}")
            setattr(self.options, k, v)
        o = self.options.validate()
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene, resolution=o.resolution)
        if o.resolution is not None and isinstance(scene, Scene):
            self.scene.camera.width, self.scene.camera.height = o.resolution
        self.width, self.height = self.scene.camera.width, self.scene.camera.height
        if state is not None and len(state.r1_sq) != self.width * self.height:
            raise ValueError(f"the progressive state has {len(state.r1_sq)} pixels, the image "
                             f"{self.width}x{self.height} = {self.width * self.height}")
        if isinstance(device, Device):
            self.devices = [device]
        elif isinstance(device, (list, tuple)):
            self.devices = list(device)
        else:
            self.devices = open_devices(device)
        self.device = self.devices[0]
        self.kernel = smoothing.get_kernel(o.kernel)
        self.laplacian_kernel = smoothing.get_kernel(o.laplacian_kernel, for_laplacian=True)
        self.shares = photon_shares(o.photons_per_pass, len(self.devices))
        for dev, share in zip(self.devices, self.shares):      # before any buffer is allocated
            check_resources(dev, self.width, self.height, share, o.photon_slots,
                            laplacian_every=o.laplacian_every, scene=self.scene)
        self.kernels: list[PassKernels] = []
        for dev, share in zip(self.devices, self.shares):
            ds = DeviceScene(dev, self.scene, bvh=self.kernels[0].dscene.bvh if self.kernels else None)
            self.kernels.append(PassKernels(
                device=dev, scene=self.scene, width=self.width, height=self.height, photons_per_pass=share,
                radiance_kernel=self.kernel, laplacian_kernel=self.laplacian_kernel, photon_slots=o.photon_slots,
                eye_depth=o.eye_depth, photon_depth=o.photon_depth, laplacian_every=o.laplacian_every,
                laplacian=o.estimate_error, dscene=ds))
        self.passes = self.kernels[0]
        self._pool = ThreadPoolExecutor(len(self.kernels)) if len(self.kernels) > 1 else None
        P = self.width * self.height
        if state is None:
            if o.radius is not None:
                self.check_radius(o.radius)
            r1 = o.radius if o.radius is not None else self.default_radius()
            r1_sq = np.full(P, r1 * r1)
            state = ProgressiveState.new(r1_sq, r1_sq * o.laplacian_radius_scale ** 2)
        self.progressive = Progressive(state, o.radius_schedule, o.alpha, o.alpha_laplacian)
        self.elapsed = 0.0
        self._eye = None
        self.log: list[dict] = []

    def check_radius(self, radius: float):
        """A radius from 1e-6 to 10 scene diagonals: below, float32 positions cannot resolve it
        (and no photon is ever found); above, every photon lands in every disc and R^4 overflows."""
        lo, hi = self.scene.bounds()
        diag = float(np.linalg.norm(hi - lo)) or 1.0
        if not 1e-6 * diag <= radius <= 10.0 * diag:
            raise ValueError(f"render option radius = {radius!r}: must be between {1e-6 * diag:.3g} and "
                             f"{10 * diag:.3g} (1e-6 to 10 times the scene's diagonal {diag:.3g})")

    def default_radius(self) -> float:
        """The radius at which a disc holds ``radius_photons`` photons of one pass on average:
        R^2 = k A / (pi n), with A the diffuse surface area and n the photons one pass stores,
        counted by a pilot photon pass (pass index 0, which no render pass uses). It follows
        the photon count and the scene's scale, so one default fits every scene."""
        o = self.options
        stored = sum(self._photons(0))
        area = self.scene.diffuse_area()
        if stored == 0 or area <= 0:
            lo, hi = self.scene.bounds()
            return 0.01 * float(np.linalg.norm(hi - lo)) or 1.0
        return float(np.sqrt(o.radius_photons * area / (np.pi * stored)))

    def _each(self, fn):
        """fn(index, kernels) on every device, concurrently when there are several."""
        if self._pool is None:
            return [fn(0, self.kernels[0])]
        return list(self._pool.map(lambda ik: fn(*ik), enumerate(self.kernels)))

    def _photons(self, pass_index: int) -> list[int]:
        """One pass of photons split between the devices: device k traces its share with global
        photon indices from offset_k, so the union is the same photons whatever the split."""
        offsets = np.concatenate([[0], np.cumsum(self.shares)[:-1]])
        n_total = self.options.photons_per_pass
        return self._each(lambda i, k: k.photons(self.options.seed, pass_index, self.shares[i],
                                                 int(offsets[i]), n_total))

    @property
    def state(self) -> ProgressiveState:
        return self.progressive.state

    # one pass ---------------------------------------------------------------------------
    def step(self) -> dict:
        """Run one pass (eye, photons, grid, gather, statistics) and return its log record."""
        o, st = self.options, self.state
        t0 = time.perf_counter()
        j = st.passes + 1
        if o.mode == "sppm" or self._eye is None:
            # ppm: the fixed hitpoints come from pass 0's random numbers, so a resume recomputes them.
            # Every device traces the same eye rays; the host keeps the first device's weights.
            eyes = self._each(lambda i, k: k.eye(o.seed, j if o.mode == "sppm" else 0, jitter=(o.mode == "sppm")))
            self._eye = eyes[0]
        eye = self._eye
        r2, rl2 = self.progressive.radii()
        for k in self.kernels:
            k.set_grid(r2, rl2, eye.valid)
        self._photons(j)
        g = self._each(lambda i, k: k.gather(r2, rl2))
        g = g[0] if len(g) == 1 else GatherResult(*(sum(getattr(x, f) for x in g) for f in
                                                     ("flux", "count", "lap", "lap_count")))
        t1 = time.perf_counter()
        self.progressive.update(eye.weight, eye.valid, eye.direct, g.flux, g.count, g.lap, o.photons_per_pass)
        est = self.estimate(luminance_only=(o.channel == "luminance")) if o.estimate_error else None
        t2 = time.perf_counter()
        self.elapsed += t2 - t0
        rec = self._record(est, r2, rl2, host=t2 - t1)
        self.log.append(rec)
        return rec

    def estimate(self, pixels=None, luminance_only: bool = False) -> ErrorEstimate:
        """The error estimate now, for all pixels (or some) and channels (or luminance only)."""
        prog = self.progressive
        if pixels is not None or luminance_only:
            prog = prog.view(pixels, luminance_only)
        return estimate(prog, self.kernel.k2, self.options.confidence, self.options.samples, self.photon_bound)

    @property
    def photon_bound(self) -> float:
        """K(0) times the largest flux (scalar) one photon of a pass carries: each carries the
        total scalar power over the photons of its pass; RR and glass only lower it, except
        colour-normalised Russian roulette, which can raise a channel by 1/max(albedo)."""
        return float(self.kernel.coeffs[0] * self.passes.total_scalar_power / self.options.photons_per_pass)

    def current_error(self, est: ErrorEstimate) -> float:
        o = self.options
        return est.summary("bound", o.channel, o.relative)[o.metric]

    def _record(self, est: ErrorEstimate | None, r2, rl2, host: float) -> dict:
        o, st = self.options, self.state
        valid = st.n_valid > 0
        base = {"pass": st.passes, "photons": st.emitted, "time": self.elapsed,
                "stage_seconds": {**self.stage_times(), "host": host}}
        if est is None:
            return base
        summ = lambda w: est.summary(w, o.channel, o.relative)  # noqa: E731
        err = summ("bound")
        err.update(target=o.error, metric=o.metric, relative=o.relative, channel=o.channel)
        rec = {
            **base,
            "mean_radius": float(np.sqrt(r2[valid]).mean()) if valid.any() else None,
            "laplacian_radius": float(np.sqrt(rl2[valid]).mean()) if valid.any() else None,
            "stored_photons": int(sum(k.times.stored for k in self.kernels)),
            "error": err, "bias": summ("bias"), "noise": summ("noise"),
            "flagged": float(est.flagged()[valid].mean()) if valid.any() else 0.0,   # unfiltered, cheap
            "probes": self._probes(),
        }
        if getattr(self, "reference", None) is not None:
            rec["actual"] = self.actual_error(est)
        return rec

    def stage_times(self) -> dict:
        """Seconds per stage so far, summed over devices."""
        out: dict = {}
        for k in self.kernels:
            for name, v in k.times.as_dict().items():
                out[name] = out.get(name, 0.0) + v
        return out

    def _probes(self) -> list:
        pts = self.options.probes
        if pts is None:
            W, H = self.width, self.height
            pts = [(W // 2, H // 2), (W // 4, 3 * H // 4), (3 * W // 4, H // 4)]
        idx = [int(y) * self.width + int(x) for x, y in pts]
        est = self.estimate(pixels=idx)
        return [{"x": int(x), "y": int(y), "L": est.radiance[n, :3].tolist(), "bound": est.bound[n, :3].tolist(),
                 "bias": est.bias[n, :3].tolist(), "noise": est.noise[n, :3].tolist()}
                for n, (x, y) in enumerate(pts)]

    def actual_error(self, est: ErrorEstimate) -> dict:
        ref = self.reference.reshape(-1, 3) @ np.array([0.2126, 0.7152, 0.0722])
        d = (est.radiance[:, -1] - ref)[est.covered]
        return {"mean": float(np.abs(d).mean()), "rmse": float(np.sqrt((d * d).mean())),
                "relative_mean": float((np.abs(d) / np.maximum(np.abs(ref[est.covered]), 1e-3 * np.abs(ref).mean())).mean())}

    # outputs ------------------------------------------------------------------------------
    def image(self, est: ErrorEstimate | None = None) -> np.ndarray:
        est = est or self.estimate()
        return est.radiance[:, :3].reshape(self.height, self.width, 3).astype(np.float32)

    def layers(self, est: ErrorEstimate | None = None) -> dict:
        est = est or self.estimate()
        H, W = self.height, self.width
        img = lambda a: np.asarray(a, np.float32).reshape(H, W, -1).squeeze(-1) if np.ndim(a) == 1 \
            else np.asarray(a, np.float32).reshape(H, W, -1)  # noqa: E731
        st = self.state
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = est.noise[:, 3] / np.abs(est.bias[:, 3])
        return {
            "rgb": img(est.radiance[:, :3]), "bias": img(est.bias[:, :3]), "noise": img(est.noise[:, :3]),
            "error": img(est.bound[:, :3]), "error_Y": img(est.bound[:, 3]), "bias_Y": img(est.bias[:, 3]),
            "noise_Y": img(est.noise[:, 3]), "noise_bias_ratio": img(ratio),
            "laplacian": img(est.laplacian[:, :3]), "radius": img(np.sqrt(self.progressive.bias_radius_sq())),
            "laplacian_radius": img(np.sqrt(self.progressive.radii()[1])),
            "photons": img(st.s_count), "flagged": img(self.flagged(est).astype(np.float32)),
        }

    def flagged(self, est: ErrorEstimate) -> np.ndarray:
        """The flag mask with the image's shape: neighbour filter, and a dilation of about the
        Laplacian radius in pixels (1 pixel at 64 px across, so it scales with the resolution)."""
        dilate = max(1, round(min(self.width, self.height) / 64))
        return est.flagged((self.height, self.width), dilate=dilate)

    def metadata(self) -> dict:
        o = self.options
        return {"ppm_cl_version": __version__, "scene": str(self.scene.path), "device": self.device.info,
                "devices": [d.info for d in self.devices], "photon_shares": list(self.shares),
                "options": json.loads(json.dumps(asdict(o), default=list)),
                "passes": self.state.passes, "photons": self.state.emitted, "seconds": self.elapsed,
                "k2": self.kernel.k2, "nu": "passes - 1"}

    # checkpoints ----------------------------------------------------------------------------
    def save_checkpoint(self, path: str | os.PathLike):
        """Atomically: written to a temporary file next to ``path``, then renamed over it."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        meta = {"scene": str(Path(self.scene.path).resolve()), "options": asdict(self.options),
                "elapsed": self.elapsed, "version": __version__,
                "devices": [d.device.name.strip() for d in self.devices]}
        with open(tmp, "wb") as f:
            np.savez(f, __meta__=np.array(json.dumps(meta, default=list)), **self.state.arrays())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)

    @classmethod
    def resume(cls, path: str | os.PathLike, device: Device | str | None = None, **overrides) -> "Renderer":
        try:
            with open(path, "rb") as f:
                if not zipfile.is_zipfile(f):
                    raise ValueError("not a .npz archive: empty, truncated or another kind of file")
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["__meta__"]))
                arrays = {k: z[k] for k in z.files if k != "__meta__"}
            opts, scene_path, elapsed = dict(meta["options"]), meta["scene"], float(meta["elapsed"])
            state = ProgressiveState.from_arrays(arrays)
        except KeyError as err:
            what = str(err.args[0]).split(" is not a file in the archive")[0]
            raise ValueError(f"checkpoint {path}: not a ppm-cl checkpoint (no {what!r})") from None
        except (OSError, EOFError, ValueError, TypeError, zipfile.BadZipFile, zlib.error) as err:
            raise ValueError(f"checkpoint {path}: cannot be read ({type(err).__name__}: {err})") from None
        if opts.get("resolution") is not None:
            opts["resolution"] = tuple(opts["resolution"])
        if opts.get("probes") is not None:
            opts["probes"] = [tuple(p) for p in opts["probes"]]
        opts.update(overrides)
        names = {f.name for f in fields(RenderOptions)}
        if device is None and not os.environ.get("PPM_CL_DEVICE") and meta.get("devices"):
            device = ",".join(meta["devices"])      # the same device set: bit-identical continuation
        try:
            r = cls(scene_path, RenderOptions(**{k: v for k, v in opts.items() if k in names}), device, state=state)
        except (SceneError, ResourceError):
            raise                                           # they name the scene file / the numbers
        except ValueError as err:
            raise ValueError(f"checkpoint {path}: {err}") from None
        r.elapsed = elapsed
        return r

    # the loop ------------------------------------------------------------------------------
    def run(self, on_pass=None, checkpoint: str | os.PathLike | None = None, checkpoint_every: int = 0,
            handle_signals: bool = False) -> str:
        """Passes until a cap or the target; returns the stop reason. ``on_pass(renderer, rec)``
        is called after every pass. With ``handle_signals`` SIGINT/SIGTERM end the loop after
        the pass in flight (reason ``'interrupted:SIGINT'``)."""
        o = self.options
        stop = {"signal": None}
        old = {}
        if handle_signals:
            def handler(signum, frame):
                stop["signal"] = signal.Signals(signum).name
            for s in (signal.SIGINT, signal.SIGTERM):
                old[s] = signal.signal(s, handler)
        try:
            while True:
                if self.state.passes >= o.pass_cap:
                    return "passes"
                if o.max_time is not None and self.elapsed >= o.max_time:
                    return "max_time"
                rec = self.step()
                if on_pass:
                    on_pass(self, rec)
                if checkpoint and checkpoint_every and self.state.passes % checkpoint_every == 0:
                    self.save_checkpoint(checkpoint)
                if stop["signal"]:
                    return f"interrupted:{stop['signal']}"
                err = rec["error"][o.metric] if "error" in rec else float("nan")
                if o.error is not None and self.state.passes >= max(o.min_passes, 2) and err <= o.error:
                    return "error"
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    def predicted_seconds(self, target: float) -> float | None:
        """Time to reach ``target`` from a least-squares fit of log(error) against log(photons)
        over the second half of the passes so far (None while there are too few, or no decrease)."""
        m = self.options.metric
        pts = [(r["photons"], r["error"][m], r["time"]) for r in self.log if r["error"][m] and np.isfinite(r["error"][m])]
        if len(pts) < 4:
            return None
        pts = pts[len(pts) // 2:]
        x, y, t = (np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), [p[2] for p in pts])
        if len(x) < 2 or np.ptp(x) == 0:
            return None
        slope, icept = np.polyfit(x, y, 1)
        if slope >= 0:
            return None
        need = math.exp((math.log(target) - icept) / slope)
        rate = pts[-1][0] / max(t[-1], 1e-9)
        return max(0.0, (need - pts[-1][0]) / rate)


def photon_shares(n: int, n_devices: int) -> list[int]:
    """Photons per device: an equal split, the remainder to the first devices."""
    base, extra = divmod(int(n), n_devices)
    return [base + (1 if i < extra else 0) for i in range(n_devices)]


def render(scene, device=None, **options) -> RenderResult:
    """Render ``scene`` (a path or a :class:`Scene`) and return the image and its error estimate."""
    r = Renderer(scene, RenderOptions(), device, **options)
    reason = r.run()
    est = r.estimate()
    return RenderResult(r.image(est), est, r.log, reason, r.state.passes, r.state.emitted, r.elapsed,
                        r.metadata())


__all__ = ["RenderOptions", "Renderer", "RenderResult", "render", "schedule_factor"]

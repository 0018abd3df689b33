"""Progressive statistics on the host, in float64: radius schedules and per-pass sums.

Two radius schedules for the radiance estimate:

* ``ppm`` (Hachisuka, Ogaki, Jensen 2008), per hitpoint and data dependent:
  ``N' = N + alpha M``, ``R'^2 = R^2 (N + alpha M) / (N + M)``, ``tau' = (tau + Phi_M) R'^2 / R^2``,
  image ``L = tau / (R^2 i)`` after i passes (the kernel is normalised, so no pi; see below).
* ``pppm`` (Knaus and Zwicker 2011), a global sequence ``R_j^2 = R_1^2 prod_{k<j} (k + alpha)/(k + 1)``;
  the image is the plain average of independent per-pass estimates.

The Laplacian of radiance always uses its own global sequence with exponent ``alpha_laplacian``
(default 4/5): with the density's alpha = 2/3 its variance, which grows like 1/(N R^6), would not
fall (see docs/error-framework.md). Per pass j and pixel we form

    L_j  = W_j (sum K Phi) / R_j^2 + direct_j         (RGB and luminance)
    DL_j = W_j (sum dK Phi) / R_lap,j^4

where each photon's flux Phi already carries the 1/N_e,j of its pass (the photon kernel divides
the lights' power by the photons emitted), so the classic ``tau / (R^2 N_e,total)`` becomes
``tau / (R^2 i)`` after i passes of equal size. We keep the running sums the error bound needs (``sum L``, ``sum L^2``, ``sum R^2 L``, ``sum R^2``,
``sum R^4``, ``sum DL``, ``sum DL^2``, and with ``q_j = R_j^2 DL_j``: ``sum q``, ``sum q^2``,
``sum L q``), and ``sum 1/R^2`` for the adaptive radius (``ppm_cl.adaptive``: with
``adaptive_radius`` each pixel's R_j is ``scale`` times the global one, frozen per block of passes;
every sum above is at the radius actually used). Memory is fixed: nothing grows with the number of
passes.

With ``device_sums`` (the default for an image on the global schedule) the image's passes are not
folded here but on the device (:meth:`Progressive.update_on_device`, ``ppm_cl/device_sums.py``):
the same terms in float32 partial sums of at most 8 passes, added into these float64 sums at fixed
pass numbers; :attr:`Progressive.state` shows both. The sensors and the per-pixel schedule use
:meth:`Progressive.update`.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .constants import LUMINANCE_WEIGHTS

LUMA = np.array(LUMINANCE_WEIGHTS)
#: Pixels per block of :meth:`Progressive.update`: its per-pass terms (three (rows, 4) float64
#: buffers and a few (rows, 3) ones, ~0.5 MB) stay in a core's L2 cache.
UPDATE_ROWS = 4096
#: Threads of :meth:`Progressive.update` (the device waits for it, so on a 2-core CPU device a
#: second thread is a free core): its blocks split into this many contiguous runs of rows, each
#: thread with its own buffers, every operation still elementwise on its own rows, so the sums are
#: the same bit for bit whatever the split (tests/test_progressive.py). Images smaller than
#: ``UPDATE_THREADS * UPDATE_ROWS * 2`` pixels stay on one thread (the hand-off costs more). The
#: helper threads live for one update (~0.1 ms to start against ~75 ms of work at 512x384), so none
#: is left alive at exit (cli.exit_now takes the slow exit while a non-daemon thread lives).
UPDATE_THREADS = 2


def split_blocks(bounds: list, threads: int) -> list[list]:
    """``bounds`` in ``threads`` contiguous runs of about equal length (one run when there are
    fewer than 2 blocks per thread)."""
    if threads < 2 or len(bounds) < 2 * threads:
        return [bounds]
    k = -(-len(bounds) // threads)
    return [bounds[i:i + k] for i in range(0, len(bounds), k)]


#: The radius schedules: "global" (Knaus & Zwicker 2011: one radius sequence R_j^2 = R_1^2 prod
#: (k + alpha)/(k + 1), so passes are independent) and "per-pixel" (Hachisuka et al. 2008: each
#: hitpoint shrinks its own radius by its photon count). "pppm" and "ppm" are the older spellings.
SCHEDULES = ("global", "per-pixel")
SCHEDULE_ALIASES = {"pppm": "global", "ppm": "per-pixel"}
#: State arrays newer than some checkpoints, and their values before any pass.
OPTIONAL_ARRAYS = {"s_ir2": lambda P: np.zeros(P), "scale": lambda P: np.ones(P),
                   **{k: (lambda P: np.zeros(P)) for k in ("s_a", "s_aa", "s_b", "s_bb", "s_ab", "s_e", "s_ee", "edge")}}


def block_bounds(n: int, rows: int) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` blocks of ``rows`` covering ``range(n)``, the last one never a single
    row (it joins the block before): numpy's matmul computes a 1-row block's luminance as a dot
    product, whose rounding differs from the matrix-vector product's in the last bit."""
    bounds = [(a, min(a + rows, n)) for a in range(0, n, rows)]
    if len(bounds) > 1 and bounds[-1][1] - bounds[-1][0] == 1:
        bounds[-2:] = [(bounds[-2][0], n)]
    return bounds


def with_luminance(rgb: np.ndarray) -> np.ndarray:
    """(P, 3) -> (P, 4): RGB plus Rec. 709 luminance."""
    out = np.empty(rgb.shape[:-1] + (4,), np.float64)
    out[..., :3] = rgb
    out[..., 3] = rgb @ LUMA
    return out


def block_last_pass(j: int, block_passes: int) -> int:
    """The last pass of the block that holds pass ``j``: passes are grouped in blocks
    ``[(k - 1) b + 1, k b]`` of ``b = block_passes`` (the project's one block notion: a cluster
    task runs one, ppm_cl.cluster; the adaptive radius is frozen over one, ppm_cl.adaptive)."""
    return ((int(j) - 1) // int(block_passes) + 1) * int(block_passes)


def schedule_factor(j: int, alpha: float) -> float:
    """R_j^2 / R_1^2 = prod_{k=1}^{j-1} (k + alpha)/(k + 1) for pass j = 1, 2, ..."""
    k = np.arange(1, j, dtype=np.float64)
    return float(np.exp(np.sum(np.log((k + alpha) / (k + 1.0)))))


@dataclass
class ProgressiveState:
    """Everything needed to continue a render exactly (the checkpoint is this, saved)."""

    passes: int
    emitted: int                 # photons emitted in all passes so far
    r1_sq: np.ndarray            # (P,) initial radius^2
    rl1_sq: np.ndarray           # (P,) initial Laplacian radius^2
    r_sq: np.ndarray             # (P,) current radiance radius^2 (ppm schedule: per hitpoint)
    n_acc: np.ndarray            # (P,) ppm: accumulated photon count N
    tau: np.ndarray              # (P, 3) ppm: accumulated flux
    direct_sum: np.ndarray       # (P, 3) sum of direct terms
    s_l: np.ndarray              # (P, 4) sum L_j
    s_ll: np.ndarray             # (P, 4) sum L_j^2
    s_rl: np.ndarray             # (P, 4) sum R_j^2 L_j
    s_r2: np.ndarray             # (P,) sum R_j^2
    s_r4: np.ndarray             # (P,) sum R_j^4
    s_d: np.ndarray              # (P, 4) sum DL_j
    s_dd: np.ndarray             # (P, 4) sum DL_j^2
    s_q: np.ndarray              # (P, 4) sum q_j, q_j = R_j^2 DL_j (the per-pass bias / (k2/2))
    s_qq: np.ndarray             # (P, 4) sum q_j^2
    s_lq: np.ndarray             # (P, 4) sum L_j q_j
    s_count: np.ndarray          # (P,) photons within R, summed over passes
    n_valid: np.ndarray          # (P,) passes in which the pixel had a diffuse hitpoint
    s_wy: np.ndarray             # (P,) sum of the eye weights' luminance (for the no-photon bound)
    s_ir2: np.ndarray            # (P,) sum 1 / R_j^2 of the radii actually used (the adaptive radius' variance model)
    scale: np.ndarray            # (P,) radius scale of the current block (adaptive_radius; 1 otherwise)
    # the two-radius check (ppm_cl/estimate.py, two_radius): per pass, luminance, photon part only,
    # a_j = L_j - M_j (M_j the radiance kernel's estimate at the Laplacian radius) and
    # b_j = (R_j^2 - R_lap,j^2) DL_j, so that a_j - 1/2 k2 b_j has mean 0 where radiance is locally
    # quadratic over the Laplacian's disc
    s_a: np.ndarray              # (P,) sum a_j
    s_aa: np.ndarray             # (P,) sum a_j^2
    s_b: np.ndarray              # (P,) sum b_j
    s_bb: np.ndarray             # (P,) sum b_j^2
    s_ab: np.ndarray             # (P,) sum a_j b_j
    # edge rays (ppm_cl/footprint.py): the emission seen, E_j (luminance), and the current block's marks
    s_e: np.ndarray              # (P,) sum E_j
    s_ee: np.ndarray             # (P,) sum E_j^2
    edge: np.ndarray             # (P,) 1 where the current block's eye passes add edge rays

    @classmethod
    def new(cls, r1_sq: np.ndarray, rl1_sq: np.ndarray) -> "ProgressiveState":
        P = len(r1_sq)
        z = lambda *s: np.zeros((P, *s))  # noqa: E731
        return cls(0, 0, np.asarray(r1_sq, float).copy(), np.asarray(rl1_sq, float).copy(),
                   np.asarray(r1_sq, float).copy(), z(), z(3), z(3), z(4), z(4), z(4), z(), z(), z(4), z(4), z(4), z(4), z(4), z(), z(), z(), z(),
                   np.ones(P), z(), z(), z(), z(), z(), z(), z(), z())

    def arrays(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_arrays(cls, d: dict) -> "ProgressiveState":
        kw = {}
        P = len(d["r1_sq"])
        for f in fields(cls):
            if f.name not in d and f.name in OPTIONAL_ARRAYS:     # a checkpoint from before they existed
                kw[f.name] = OPTIONAL_ARRAYS[f.name](P)
                continue
            v = d[f.name]
            kw[f.name] = int(v) if f.name in ("passes", "emitted") else np.array(v, np.float64)
        return cls(**kw)


class _WithPending(ProgressiveState):
    """A state whose sums include the device's partial sums (:class:`Progressive`'s ``state`` with
    device sums): every other field is the float64 state's own, and the sums are read from the
    device and added up, into new arrays, the first time one of them is read (most reads between
    flushes, of ``passes`` or the radii, need none)."""

    def __init__(self, state: ProgressiveState, ds):
        from .device_sums import FIELDS
        self.__dict__.update({f.name: getattr(state, f.name) for f in fields(state) if f.name not in FIELDS})
        self.__dict__["_fill"] = (state, ds, ds.version)

    def _source(self):
        """(float64 state, DeviceSums) that the sums still to be added up come from; None once
        they are. A state read before the device took more passes refuses: it would mix two."""
        fill = self.__dict__.get("_fill")
        if fill is None:
            return None
        state, ds, version = fill
        if ds.version != version:
            raise RuntimeError(f"a progressive state of pass {self.passes} read after the device's sums moved on: "
                               "read Progressive.state again")
        return state, ds

    def __getattr__(self, name):               # only for what is not set yet: the sums, once
        src = self._source()
        if src is None:
            raise AttributeError(name)
        del self.__dict__["_fill"]
        self.__dict__.update(src[1].added(src[0]))
        return getattr(self, name)

    def selected(self, sel, luminance_only: bool) -> dict | None:
        """The fields of :meth:`Progressive.view` (rows ``sel``, the luminance column of the (P, 4)
        sums), the sums added up for those alone, without adding up the whole state (None once
        it is: then the plain view is as cheap). A record's luminance view holds a quarter of
        the sums' bytes, the probes a few pixels."""
        src = self._source()
        if src is None:
            return None
        from .device_sums import FIELDS
        state, ds = src
        out = {}
        for f in fields(state):
            if f.name not in FIELDS:
                a = getattr(state, f.name)
                out[f.name] = _select(a, sel, luminance_only) if isinstance(a, np.ndarray) else a
        out.update(ds.selected(state, sel, luminance_only))
        return out


def _select(a: np.ndarray, sel, luminance_only: bool) -> np.ndarray:
    """``a``'s rows ``sel`` and, with ``luminance_only``, the last column of a (P, 4) array."""
    a = a[sel]
    return a[:, 3:] if luminance_only and a.ndim == 2 and a.shape[1] == 4 else a


class Progressive:
    """Applies the radius schedules and accumulates the per-pass statistics."""

    def __init__(self, state: ProgressiveState, schedule: str = "global", alpha: float = 2 / 3,
                 alpha_laplacian: float = 0.8, adapt=None, device_sums=None, pending: dict | None = None):
        schedule = SCHEDULE_ALIASES.get(schedule, schedule)
        if schedule not in SCHEDULES:
            raise ValueError(f"radius schedule {schedule!r}: choose one of {SCHEDULES}")
        if not 0.0 < alpha < 1.0:
            raise ValueError(f"alpha = {alpha}: must be in (0, 1)")
        if not 0.0 < alpha_laplacian <= 1.0:
            raise ValueError(f"alpha_laplacian = {alpha_laplacian}: must be in (0, 1]")
        if adapt is not None and schedule != "global":
            raise ValueError("the adaptive radius scales the global schedule's radii: radius_schedule = 'global'")
        if device_sums is not None and schedule != "global":
            raise ValueError("the device sums add the global schedule's passes: radius_schedule = 'global'")
        self.schedule, self.alpha, self.alpha_laplacian = schedule, alpha, alpha_laplacian
        #: ppm_cl.device_sums.DeviceSums, or None: each pass's sums are added on the device into
        #: float32 partial sums, which :meth:`flush` adds into the float64 ``state`` at pass numbers
        #: fixed in advance (device_sums.flush_due); :attr:`state` reads see both
        self.device_sums = device_sums
        self._view = None        # (passes, the state read last): Progressive.state with device sums
        self.state = state
        if pending:                        # a checkpoint's partial sums (:meth:`pending_arrays`)
            self.restore_pending(pending)
        #: ppm_cl.adaptive.RadiusAdaptation, or None: at the end of each block of passes it sets
        #: ``state.scale``, which multiplies the next block's radiance radii
        self.adapt = adapt
        self.luminance_only = False

    # the device's partial sums ---------------------------------------------------------
    @property
    def state(self) -> ProgressiveState:
        """The statistics after the last pass: the float64 sums, plus (with device sums) the
        partial sums not yet flushed, added into a copy that is kept until the next pass. Reading
        never flushes, so it never changes the sums' rounding."""
        ds = self.device_sums
        if ds is None or ds.pending == 0:
            return self._state
        if self._view is None or self._view[0] != self._state.passes:
            self._view = (self._state.passes, _WithPending(self._state, ds))
        return self._view[1]

    @state.setter
    def state(self, state: ProgressiveState) -> None:
        """Replace the statistics (a resume, a cluster block's fresh sums): any partial sums on
        the device are dropped (a state read from here already holds them)."""
        self._view = None
        self._state = state
        if self.device_sums is not None and self.device_sums.pending:
            self.device_sums.zero()

    def flush(self) -> None:
        """Add the device's partial sums into the float64 sums and zero them (at the pass numbers
        of device_sums.flush_due, and where a cluster block ends)."""
        ds = self.device_sums
        if ds is not None and ds.pending:
            self._view = None
            ds.flush_into(self._state)

    def any_nonzero(self, name: str) -> bool:
        """Whether sum ``name`` is nonzero at any pixel (the float64 sums, then the device's
        partial sums of that one sum: no whole state is added up for it)."""
        if np.any(getattr(self._state, name)):
            return True
        ds = self.device_sums
        if ds is None or not ds.pending:
            return False
        from .device_sums import FIELDS
        return bool(np.any(ds.read_sum(FIELDS.index(name)))) if name in FIELDS else False

    def pending_arrays(self, lazy: bool = False) -> dict:
        """What a checkpoint stores besides :meth:`committed`'s arrays: the partial sums not yet
        flushed, by sum name, with ``passes`` and ``unit`` (none without), so that a resume
        continues bit for bit; ``lazy``: each sum a callable that reads it (checkpoint.write_npz
        writes them one at a time)."""
        ds = self.device_sums
        if ds is None or ds.pending == 0:
            return {}
        return {**(ds.lazy_copy() if lazy else ds.copy()), "passes": np.int64(ds.pending), "unit": np.float64(ds.u)}

    @property
    def committed(self) -> ProgressiveState:
        """The float64 sums without the partial sums still on the device (a checkpoint stores this
        and :meth:`pending_arrays`; every other reader wants :attr:`state`)."""
        return self._state

    def restore_pending(self, pending: dict) -> None:
        """A checkpoint's partial sums: back onto the device, or, without device sums (another
        device set, or the option off), added into the float64 sums here."""
        from .device_sums import add_into
        passes, u = int(pending["passes"]), float(pending["unit"])
        ds = self.device_sums
        if ds is not None and ds.u == u:
            self._view = None
            ds.upload(pending, passes)
        else:
            add_into(self._state, pending, u)

    def view(self, pixels=None, luminance_only: bool = False) -> "Progressive":
        """The same statistics restricted to some pixels and/or to the luminance channel (the
        (P, 4) sums become (P, 1)), for cheap per-pass summaries and probe pixels."""
        sel = slice(None) if pixels is None else np.asarray(pixels)
        st = self.state
        kw = st.selected(sel, luminance_only) if isinstance(st, _WithPending) else None
        if kw is None:
            kw = {name: _select(a, sel, luminance_only) if isinstance(a, np.ndarray) else a
                  for name, a in st.arrays().items()}
        out = Progressive(ProgressiveState(**kw), self.schedule, self.alpha, self.alpha_laplacian)
        out.luminance_only = luminance_only
        return out

    # radii for the next pass j = passes + 1
    def radii(self) -> tuple[np.ndarray, np.ndarray]:
        s = self._state                  # no sum needed: no partial sums read from the device
        j = s.passes + 1
        if self.schedule == "global":
            r2 = s.r1_sq * schedule_factor(j, self.alpha) * (s.scale * s.scale)   # scale: 1 unless adaptive
        else:
            r2 = s.r_sq
        return r2, s.rl1_sq * schedule_factor(j, self.alpha_laplacian)

    def update_on_device(self, mode: int, n_emitted: int, with_lap: bool = True) -> None:
        """Fold one pass into the device's partial sums: the same terms as :meth:`update`, read
        from the pass's device buffers (``ppm_cl.device_sums.DeviceSums.add``; its direct term
        as ``DeviceSums.set_direct`` gave ``mode``); the float64 sums take them at the next flush
        (the pass numbers of ``device_sums.flush_due``)."""
        from .device_sums import flush_due
        s, ds = self._state, self.device_sums
        r2, _ = self.radii()
        self._view = None
        ds.add(mode, with_lap)
        s.r_sq = r2
        s.passes += 1
        s.emitted += int(n_emitted)
        if flush_due(s.passes, ds.block_passes):
            self.flush()
        if self.adapt is not None and self.adapt.block_end(s.passes):
            s.scale = self.adapt.scales(self)

    def update(self, weight, valid, direct, flux, count, lap, n_emitted: int, lap_k=None, emission=None):
        """Fold one pass into the state. ``weight``/``direct``/``flux``/``lap`` are (P, 3) and
        ``count`` (P,), as returned by the eye pass and the gather for this pass's radii;
        ``lap`` None: no Laplacian this pass (``estimate_error`` off), its sums stay as they are
        (0), as a zero Laplacian would leave them; ``lap_k`` (P,) the radiance kernel's luminance
        sum at the Laplacian radius (the two-radius check; None: its sums stay 0); ``emission`` (P, 3)
        the part of ``direct`` the eye rays saw (for the edge rays' sums; default all of ``direct``). Its eye weight
        is the luminance of ``weight``, exact for the sensors (weight 1) and for grey surfaces.

        The (P, 4) sums are updated in blocks of :data:`UPDATE_ROWS` pixels, so that the per-pass
        terms (L_j, DL_j, q_j and their products) stay in the cache instead of making ~20 passes
        over full-image temporaries; every operation is elementwise (the luminance a row's dot
        product), so the sums are the same bit for bit as the whole-array form
        (tests/test_progressive.py)."""
        self.flush()                  # the host adds this pass: nothing may stay on the device
        s = self.state
        r2, rl2 = self.radii()
        weight, valid, direct, flux, count = (np.asarray(x) for x in (weight, valid, direct, flux, count))
        if lap is None and lap_k is not None:
            raise ValueError("the two-radius check (lap_k) needs the Laplacian (lap)")
        lap = None if lap is None else np.asarray(lap)
        lap_k = None if lap_k is None else np.asarray(lap_k, np.float64)
        P = len(r2)
        if self.schedule == "per-pixel":
            M = np.asarray(count, np.float64)
            n_new = s.n_acc + self.alpha * M
            ratio = np.where(s.n_acc + M > 0, n_new / np.maximum(s.n_acc + M, 1e-300), 1.0)
            tau = np.empty_like(s.tau)
        bounds = block_bounds(P, UPDATE_ROWS)
        sums4 = (s.s_l, s.s_ll, s.s_rl, s.s_d, s.s_dd, s.s_q, s.s_qq, s.s_lq)

        def rows(bounds):                    # the blocks of one thread: disjoint rows, its own buffers
            bufs = [np.empty((max((b - a for a, b in bounds), default=0), 4)) for _ in range(3)]
            for a, b in bounds:
                rs = slice(a, b)
                L, DL, t = (x[:b - a] for x in bufs)
                s_l, s_ll, s_rl, s_d, s_dd, s_q, s_qq, s_lq = (x[rs] for x in sums4)
                r2b = r2[rs]
                r2c = r2b[:, None]
                w = np.asarray(weight[rs], np.float64)
                phi = w * flux[rs]                                       # sum K f Phi W
                d = direct[rs]
                for c in range(3):                                       # per channel: long loops, not (rows, 3)
                    np.divide(phi[:, c], r2b, out=L[:, c])               # L_j = phi / R_j^2 + direct_j
                    np.add(L[:, c], d[:, c], out=L[:, c])
                L[:, 3] = L[:, :3] @ LUMA
                np.add(s_l, L, out=s_l)
                np.add(s_ll, np.multiply(L, L, out=t), out=s_ll)
                np.add(s_rl, np.multiply(L, r2c, out=t), out=s_rl)
                wy = w @ LUMA
                s.s_wy[rs] += wy
                if lap is not None:
                    rl2b = rl2[rs]
                    rl4 = rl2b * rl2b
                    wl = w * lap[rs]
                    for c in range(3):
                        np.divide(wl[:, c], rl4, out=DL[:, c])           # DL_j = W lap / R_lap^4
                    DL[:, 3] = DL[:, :3] @ LUMA
                    np.add(s_d, DL, out=s_d)
                    np.add(s_dd, np.multiply(DL, DL, out=t), out=s_dd)
                    q = np.multiply(DL, r2c, out=DL)                     # q_j = R_j^2 DL_j
                    np.add(s_q, q, out=s_q)
                    np.add(s_qq, np.multiply(q, q, out=t), out=s_qq)
                    np.add(s_lq, np.multiply(L, q, out=t), out=s_lq)
                    if lap_k is not None:
                        ka = (phi @ LUMA) / r2b - wy * lap_k[rs] / rl2b
                        kb = (r2b - rl2b) * q[:, 3] / r2b
                        s.s_a[rs] += ka
                        s.s_aa[rs] += ka * ka
                        s.s_b[rs] += kb
                        s.s_bb[rs] += kb * kb
                        s.s_ab[rs] += ka * kb
                if self.schedule == "per-pixel":
                    np.multiply(s.tau[rs] + phi, ratio[rs, None], out=tau[rs])
        runs = split_blocks(bounds, UPDATE_THREADS)
        if len(runs) > 1:
            from concurrent.futures import ThreadPoolExecutor
            with ThreadPoolExecutor(len(runs) - 1, thread_name_prefix="ppm-cl-update") as pool:
                others = [pool.submit(rows, run) for run in runs[1:]]
                rows(runs[0])                            # this thread takes the first run
                for f in others:
                    f.result()
        else:
            rows(bounds)
        s.s_r2 += r2
        s.s_r4 += r2 * r2
        s.s_ir2 += 1.0 / r2
        s.s_count += count
        s.n_valid += valid
        s.direct_sum += direct
        em = np.asarray(direct if emission is None else emission, np.float64) @ LUMA
        s.s_e += em
        s.s_ee += em * em
        if self.schedule == "per-pixel":
            s.tau = tau                                  # new arrays: the caller may hold this pass's r_sq
            s.r_sq = s.r_sq * ratio
            s.n_acc = n_new
        else:
            s.r_sq = r2
        s.passes += 1
        s.emitted += int(n_emitted)
        if self.adapt is not None and self.adapt.block_end(s.passes):
            s.scale = self.adapt.scales(self)

    @staticmethod
    def _per_pass(num, denom, direct, w=None) -> np.ndarray:
        """(P, 4) float64 ``num / denom (+ direct)``, or ``w num / denom (+ direct)`` (``w`` float64:
        the product is float64, as ``w * num`` is, without a temporary), with its luminance in the
        last column."""
        out = np.empty((len(num), 4))
        if w is None:
            np.divide(num, denom[:, None], out=out[:, :3])
        else:
            np.multiply(w, num, out=out[:, :3])
            out[:, :3] /= denom[:, None]
        if direct is not None:
            out[:, :3] += direct
        out[:, 3] = out[:, :3] @ LUMA
        return out

    # estimates -----------------------------------------------------------------------
    def radiance(self) -> np.ndarray:
        """(P, 4) current radiance estimate (RGB + luminance; (P, 1) luminance in a luminance view)."""
        s = self.state
        i = max(s.passes, 1)
        if self.schedule == "global":
            return s.s_l / i
        rgb = s.tau / (s.r_sq[:, None] * i) + s.direct_sum / i
        return (rgb @ LUMA)[:, None] if self.luminance_only else with_luminance(rgb)

    def bias_radius_sq(self) -> np.ndarray:
        """The R^2 in B = 1/2 R^2 k2 DL that matches the estimator: the mean of the per-pass R_j^2,
        for both schedules. For ``pppm`` the image is the average of the per-pass estimates; for
        classic ``ppm`` it is too: with tau_i = sum_j Phi_j R_(i+1)^2 / R_j^2 (the R'^2/R^2
        rescaling telescopes), tau_i / (R_(i+1)^2 i) = (1/i) sum_j Phi_j / R_j^2. The "current
        radius" reading underestimates the bias by the ratio of the two (measured on point-plane,
        R_1 = 0.5, 64 passes, centre: actual error -0.029; current radius -0.014; mean R_j^2
        -0.021, the rest being the Laplacian's own smoothing at its larger radius)."""
        s = self.state
        return s.s_r2 / max(s.passes, 1)

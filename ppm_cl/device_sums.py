"""The image's per-pass statistics on the device, flushed into the host's float64 sums (issue 15).

:meth:`ppm_cl.progressive.Progressive.update` folds each pass into ~43 float64 sums per pixel on
the host: at 512x384 that is ~150 MB of memory traffic and 31-45 ms of a 165-230 ms default pass
on 2 cores, plus the eye weights, the direct term and the gather read back to feed it. Here one
kernel (``cl/sums.cl``, ``add_pass``) adds the same terms into float32 *partial* sums on the
device, straight from the pass's own buffers (eye weights, gather flux and Laplacian, the radii the
gather used, and the direct term, composed there as ``Renderer.direct_term`` composes it unless the
host must: ppm mode's cached direct light, lights the host evaluates); ``check_pass`` first checks
that every input is finite (the host reads them back only then, to name the pixel). The host adds
the partial sums into its float64 state every :data:`FLUSH_PASSES` passes and at every block end,
then zeroes them. Measured side by side at 512x384, 100k photons: a pass 16 % shorter on
smallppm (230 -> 193 ms, the mean over 63 passes with their records) and 17 % on cornell-caustics
(docs/performance.md, "Round six"), for 47 floats a pixel of device memory.

**Why this is safe for 10^6 passes.** A float32 partial sum never holds more than
:data:`FLUSH_PASSES` terms, so its relative rounding error is at most ~FLUSH_PASSES x 2^-24
(5e-7) of that flush interval's sum, whatever the pass count; the running totals are float64, to
which a flush adds with 2^-53 rounding, as the host update does each pass. A pure float32
accumulator would be off by 0.26 % (median) adding 8 passes to a million passes' sums, and would
lose a pass entirely once its sum is 2^24 times a term (tests/test_device_sums.py). Radii enter in
units of a power of two near the first pass's radius^2 where that is outside 2^+-20 (:func:`unit`),
so R^4 and DL^2 stay far from float32's range at any scene scale; multiplying the sums back by
powers of two is exact.

**Determinism.** Flushes happen at pass numbers only (multiples of :data:`FLUSH_PASSES` and block
ends), never because somebody read the state: a read *materialises* (float64 totals plus the
pending partial sums, in new arrays, the first time a sum is read) and leaves the accumulation as
it was. So a seed gives the same sums bit for bit whether or not records (``record_spacing``),
previews, checkpoints or the final outputs read them, and a checkpoint written between flushes
stores the partial sums apart (``checkpoint.PENDING_PREFIX``), so a resumed render continues bit
for bit.

The terms differ from the host update's in float32 rounding only (the inputs are float32
already): the sums agree to 1e-7 of their largest value, the bound to 2e-7 of a pixel's own numbers
(3e-6 at a lamp seen in every pass of ppm mode, where the variance's cancellation is largest;
tests/test_device_sums.py).
"""
from __future__ import annotations

import threading

import numpy as np

#: Passes a float32 partial sum may hold before it is added into the float64 totals (and at every
#: block end, whichever comes first).
FLUSH_PASSES = 8
#: 'auto' turns the device sums on only for renders that may run this many passes: they save the
#: host's update at the passes no record reads, and a shorter render records nearly every pass
#: (``record_spacing``: 11 of the first 16), where reading the sums back costs about what the host's
#: update does (29 against 34 ms at 512x384); a 1-pass first image took 0.96 s with them against
#: 0.87 s without (docs/performance.md, "Round six").
MIN_PASSES = 2 * FLUSH_PASSES

#: The sums this kernel keeps, in plane order: (ProgressiveState field, channels, power of u the
#: device value carries: host value = device value * u**power).
PLANES = (("s_l", 4, 0), ("s_ll", 4, 0), ("s_rl", 4, 1), ("s_d", 4, -2), ("s_dd", 4, -4), ("s_q", 4, -1),
          ("s_qq", 4, -2), ("s_lq", 4, -1), ("s_wy", 1, 0), ("s_r2", 1, 1), ("s_r4", 1, 2), ("s_ir2", 1, -1),
          ("s_count", 1, 0), ("n_valid", 1, 0), ("direct_sum", 3, 0), ("s_e", 1, 0), ("s_ee", 1, 0))
#: The field names, for checkpoints and tests.
FIELDS = tuple(n for n, _, _ in PLANES)


#: Initial radii^2 (median) within 2^+-UNIT_FREE_LOG2 keep u = 1 (no scaling at the flush): R^4
#: and DL^2 of such radii are far inside float32's range (R_lap^4 >= 2^-80 ~ 1e-24 with R_lap = 3 R).
UNIT_FREE_LOG2 = 20


def unit(r1_sq: np.ndarray) -> float:
    """u: 1 where the median positive initial radius^2 lies within 2^+-:data:`UNIT_FREE_LOG2` (every
    shipped scene), else the power of two nearest it (1 if there is none)."""
    r = np.asarray(r1_sq, np.float64)
    r = r[np.isfinite(r) & (r > 0)]
    if not r.size:
        return 1.0
    e = float(np.round(np.log2(np.partition(r, r.size // 2)[r.size // 2])))   # not np.median: it imports numpy.ma
    return 1.0 if abs(e) <= UNIT_FREE_LOG2 else float(2.0 ** e)


#: Selections of at most this many pixels (the probes) are read from the device pixel by pixel.
FEW_ROWS = 64
#: cl/sums.cl's direct-term modes (DeviceSums.set_direct)
DIRECT_HOST, DIRECT_LIGHT, DIRECT_EMISSION = 0, 1, 2


def flush_due(j: int, block_passes: int) -> bool:
    """Whether pass ``j``'s end adds the partial sums into the totals: every FLUSH_PASSES passes
    and at every block end (pass numbers only, so reads never change the sums)."""
    return j % FLUSH_PASSES == 0 or j % int(block_passes) == 0


class DeviceSums:
    """The partial sums of one device's image, one float32 buffer per sum, with their kernel."""

    def __init__(self, pk, u: float, block_passes: int, light: bool = False):
        self.pk, self.u, self.block_passes = pk, float(u), int(block_passes)
        #: whether the image has shadow-ray direct light (DIRECT_LIGHT when the host sends no term)
        self.light = bool(light)
        d = pk.device
        self.P = P = pk.n_pixels
        self.kernel = d.kernel("sums.cl", "add_pass")
        self.check_kernel = d.kernel("sums.cl", "check_pass")
        self.flag = d.empty(4)
        self.lock = threading.Lock()     # the staging array: the final outputs read from two threads
        self.bufs = [d.empty(ch * P * 4) for _, ch, _ in PLANES]     # one per sum: none over 16 B a pixel
        #: the pass's direct term, or the shadow rays' irradiance the direct kernels write here
        #: (float4 a pixel: ``DirectLight.kernel_irradiance(out=)``)
        self.direct_buf = d.empty(16 * P)
        #: one sum's staging array (the largest's size, 16 B a pixel), its pages touched once: reads
        #: go a sum at a time, so the host never holds a second copy of all of them
        self.stage = np.zeros(4 * P, np.float32)
        pk.sums = self                   # its buffers are the pass's (PassKernels.buffers lists them)
        self.zero()

    def zero(self) -> None:
        import pyopencl as cl
        for b in self.bufs:
            cl.enqueue_fill_buffer(self.pk.device.queue, b, np.float32(0), 0, b.size)
        self.pending = 0                 # passes in the partial sums
        self.version = getattr(self, "version", 0) + 1     # what they hold changed (a state read before is stale)

    def set_direct(self, direct: np.ndarray | None) -> int:
        """The pass's direct term: ``direct`` (P, 3), the host's, uploaded (mode DIRECT_HOST), or
        None: the emission seen plus, with ``light`` True, W times the irradiance the direct
        kernels wrote into :attr:`direct_buf` (DIRECT_LIGHT; else DIRECT_EMISSION). Returns the
        kernels' mode."""
        import pyopencl as cl
        if direct is None:
            return DIRECT_LIGHT if self.light else DIRECT_EMISSION
        a = np.zeros((self.P, 4), np.float32)
        a[:, :3] = direct
        cl.enqueue_copy(self.pk.device.queue, self.direct_buf, a)
        return DIRECT_HOST

    def finite(self, mode: int) -> bool:
        """Whether every input of this pass is finite (``check_pass``; render.check_finite names
        what is not, from the host's copies)."""
        import pyopencl as cl
        pk, d = self.pk, self.pk.device
        cl.enqueue_fill_buffer(d.queue, self.flag, np.int32(0), 0, 4)
        d.launch(self.check_kernel, self.P, pk.hp_wgt, pk.direct, pk.out_flux, pk.out_lap, self.direct_buf,
                 np.int32(mode), self.flag)
        return int(d.read(self.flag, 1, np.int32)[0]) == 0

    def add(self, mode: int, with_lap: bool) -> None:
        """Fold this pass (the device buffers as the eye pass, the direct kernels and the gather
        left them, and the direct term of :meth:`set_direct`'s ``mode``) into the partial sums."""
        pk, d = self.pk, self.pk.device
        d.launch(self.kernel, self.P, pk.hp_wgt, pk.hp_nrm, pk.direct, pk.out_flux, pk.out_lap, pk.r2_buf,
                 pk.rl2_buf, self.direct_buf, np.int32(mode), np.float32(1.0 / self.u), np.int32(bool(with_lap)),
                 *self.bufs)
        self.pending += 1
        self.version += 1

    def read_sum(self, k: int, out: np.ndarray | None = None) -> np.ndarray:
        """Sum ``k``'s partial sums (PLANES order), (P, c) float32: into ``out`` (a new array if
        None)."""
        import pyopencl as cl
        ch = PLANES[k][1]
        a = np.empty(ch * self.P, np.float32) if out is None else out[:ch * self.P]
        cl.enqueue_copy(self.pk.device.queue, a, self.bufs[k])
        return a.reshape((self.P, ch) if ch > 1 else (self.P,))

    def _staged(self):
        """(name, partial sums) of every sum, each read into the one staging array in turn."""
        for k, (name, _, _) in enumerate(PLANES):
            yield name, self.read_sum(k, self.stage)

    def copy(self) -> dict:
        """The partial sums, sum by sum, in new arrays (what a checkpoint stores, with ``passes``
        and ``unit``)."""
        return {name: self.read_sum(k) for k, (name, _, _) in enumerate(PLANES)}

    def lazy_copy(self) -> dict:
        """As :meth:`copy`, each sum read when its entry is called (a checkpoint writes them one
        at a time)."""
        return {name: (lambda k=k: self.read_sum(k)) for k, (name, _, _) in enumerate(PLANES)}

    def added(self, state) -> dict:
        """``state``'s sums plus the partial sums, in new arrays (:func:`add_into`)."""
        with self.lock:
            return add_into(state, self._staged(), self.u, out={})

    def selected(self, state, sel, luminance_only: bool) -> dict:
        """``state``'s sums plus the partial sums at rows ``sel`` (a slice or indices; with
        ``luminance_only`` the last column of the (P, 4) sums): new arrays of the selection's size.
        A few rows (the probes: at most :data:`FEW_ROWS`) are read from the device alone."""
        rows = None if isinstance(sel, slice) else np.asarray(sel).reshape(-1)
        few = rows is not None and rows.size <= FEW_ROWS

        def column(a):
            return a[:, 3:] if luminance_only and a.ndim == 2 and a.shape[1] == 4 else a

        def parts():
            for k, (name, _, _) in enumerate(PLANES):
                yield name, column(self.read_rows(k, rows) if few else self.read_sum(k, self.stage)[sel])
        with self.lock:
            return add_into(state, parts(), self.u, out={}, pick=lambda total: column(total[sel]))

    def read_rows(self, k: int, rows: np.ndarray) -> np.ndarray:
        """Sum ``k``'s partial sums at pixels ``rows`` only, (n, c) or (n,) float32."""
        import pyopencl as cl
        ch, q = PLANES[k][1], self.pk.device.queue
        out = np.empty((len(rows), ch), np.float32)
        for i, r in enumerate(rows):
            cl.enqueue_copy(q, out[i], self.bufs[k], src_offset=int(r) * ch * 4, is_blocking=False)
        q.finish()
        return out if ch > 1 else out[:, 0]

    def flush_into(self, state) -> None:
        """Add the partial sums into ``state``'s sums and zero them."""
        with self.lock:
            add_into(state, self._staged(), self.u)
        self.zero()

    def upload(self, parts: dict, passes: int) -> None:
        """Restore partial sums (a checkpoint's: :meth:`copy`'s arrays) holding ``passes`` passes."""
        import pyopencl as cl
        for k, (name, ch, _) in enumerate(PLANES):
            a = np.ascontiguousarray(parts[name], np.float32).reshape(-1)
            if a.size != ch * self.P:
                raise ValueError(f"pending sum {name} of {a.size} values: this render needs {ch * self.P}")
            cl.enqueue_copy(self.pk.device.queue, self.bufs[k], a)
        self.pending = int(passes)
        self.version += 1


def add_into(state, parts, u: float, out=None, pick=None):
    """Add partial sums ``parts`` ((name, float32 array) pairs, or a dict by name) into ``state``'s
    sums (in place), or into new arrays in ``out`` (a dict, filled with them): float64, times
    u**power. ``pick`` (with ``out``): the part of each sum the parts are (rows, a column)."""
    power = {name: pw for name, _, pw in PLANES}
    for name, part in (parts.items() if isinstance(parts, dict) else parts):
        if name not in power:
            continue
        total = getattr(state, name)
        if pick is not None:
            total = pick(total)
        part = np.asarray(part).reshape(total.shape)                  # float32, the host's layout
        if power[name] and u != 1.0:
            part = np.multiply(part, u ** power[name], dtype=np.float64)   # exact: a power of two
        if out is None:
            np.add(total, part, out=total)                           # float32 -> float64 in the loop
        else:
            out[name] = np.add(total, part)
    return out

"""The run layer: passes until a stop, with the log, checkpoints, signals and final outputs.

The same code serves the command line and Python: ``ppm-cl render SCENE -o out/x.exr`` is
``ppm_cl.render(SCENE, output="out/x.exr")``, and both write the same files
(:class:`~ppm_cl.outputs.OutputSet`). Order of work:

1. options and scene checked, output paths checked and locked (:meth:`OutputSet.check`, an OS
   file lock held for the whole render, released by the kernel if the process dies), all
   before the first pass;
2. :func:`loop`: :meth:`Renderer.step` until the pass cap, the time cap or the error target, or
   a SIGINT/SIGTERM (the pass in flight finishes); the log gets a line per pass and the
   checkpoint is rewritten every ``checkpoint_every`` passes (on a cluster at most once every
   ``checkpoint_seconds``);
3. the outputs: EXR, JSON, PNG and the checkpoint, each written on its own, so a failure to
   write one loses none of the others (the failures are reported in :attr:`RenderResult.failed`).
"""
from __future__ import annotations

import errno
import fcntl
import math
import os
import signal
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import checkpoint as ckpt
from . import outputs
from .errors import PpmClError
from .estimate import METRICS, ErrorEstimate
from .film import FilmError, JsonlLog, read_exr, read_jsonl, write_exr, write_png
from .outputs import OutputError, OutputSet
from .render import NonFiniteError, Renderer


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
    verdict: str = ""                             # what the stop means (run.verdict)
    files: dict = field(default_factory=dict)     # what was written: name -> path
    failed: dict = field(default_factory=dict)    # what could not be written: name -> message
    sensors: object = None                        # ppm_cl.sensors.SensorStats (scenes with [[sensors]])


def loop(r: Renderer, on_pass=None, checkpoint: str | os.PathLike | None = None,
         handle_signals: bool = False) -> str:
    """Passes until a cap or the target; returns the stop reason (``passes``, ``max_time``,
    ``error``, ``interrupted:SIGINT``). ``on_pass(renderer, record)`` runs once for every pass; the
    checkpoint is saved every ``options.checkpoint_every`` passes. The target is checked at the
    passes whose full record the ``record_spacing`` schedule computes (:meth:`Renderer.step`);
    the others get a short record, which ``on_pass`` sees when the next pass is done. The last
    pass's record, and that of a pass with a checkpoint, are always full, whatever ended the
    render. With ``handle_signals``
    SIGINT/SIGTERM end the loop after the pass in flight. A step may merge several passes (a
    cluster render's block, :mod:`.cluster`): the rules are then applied after each block, and the
    checkpoint is saved whenever a block crosses a multiple of ``checkpoint_every`` and at least
    ``checkpoint_seconds`` have passed since the last one (:func:`checkpoint_due`)."""
    o = r.options
    stop = {"signal": None}
    old = {}
    if handle_signals:
        def handler(signum, frame):
            stop["signal"] = signal.Signals(signum).name
        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, handler)
    last_save = time.monotonic()
    # A short record (the schedule skipped its estimate) is passed on only once the render goes on
    # past it (at the next pass); where the render ends at it, it is completed first. So on_pass
    # (the log file) sees every pass once, the last one full, and before every checkpoint.
    pending = None

    def emit(rec):
        if on_pass:
            on_pass(r, rec)

    def end(reason: str) -> str:
        nonlocal pending
        if pending is not None:
            pending = None
            emit(r.complete_record())
        return reason
    try:
        while True:
            if r.state.passes >= o.pass_cap:
                return end("passes")
            if o.max_time is not None and r.elapsed >= o.max_time:
                return end("max_time")
            before = r.state.passes
            try:
                rec = r.step()
            except NonFiniteError as err:           # that pass is dropped; what came before stays
                end("non_finite")
                rec = {"pass": r.state.passes + 1, "non_finite": str(err)}
                r.log.append(rec)
                emit(rec)
                return "non_finite"
            if pending is not None:                  # the render went on past it
                emit(pending)
                pending = None
            checks = o.error is not None and r.state.passes >= max(o.min_passes, 2)
            save = checkpoint and checkpoint_due(r, before, time.monotonic() - last_save)
            if rec.get("estimate_skipped") and (save or stop["signal"] or r.state.passes >= o.pass_cap
                                                or o.max_time is not None and r.elapsed >= o.max_time
                                                or checks and no_light(r)):
                rec = r.complete_record()              # the render ends (or is saved) here: a full record
            if rec.get("estimate_skipped"):
                pending = rec
            else:
                emit(rec)
            if save:
                ckpt.save(r, checkpoint, compress=False)      # fast; the final one is compressed
                last_save = time.monotonic()
            if stop["signal"]:
                return end(f"interrupted:{stop['signal']}")
            if not checks:
                continue
            if no_light(r):
                return end("no_light")
            # a short record has no target value (NaN): the stop is decided at recorded passes
            if outputs.target_value(rec, o) <= o.error and outputs.target_flagged(rec, o) <= o.max_flagged:
                return end("error")
    finally:
        r.end()                                      # a cluster cancels the blocks past the stop
        for s, h in old.items():
            signal.signal(s, h)


def checkpoint_due(r: Renderer, before: int, since: float) -> bool:
    """Whether the step from pass ``before`` to ``r.state.passes`` writes the periodic checkpoint:
    it crossed a multiple of ``checkpoint_every``, and, on a cluster (whose steps are blocks, each
    of which would otherwise rewrite the whole state), ``since`` (seconds since the last one, or
    since the loop began) is at least ``checkpoint_seconds``."""
    o = r.options
    if not o.checkpoint_every or r.state.passes // o.checkpoint_every <= before // o.checkpoint_every:
        return False
    return not r.block_steps or since >= o.checkpoint_seconds


def no_light(r: Renderer) -> bool:
    """No photon has reached any hitpoint in any of the ``min_passes`` passes, no emission is seen,
    and the pilot pass gathered at the scene-average radius finds no photon near any pixel-centre
    hitpoint either (:attr:`Renderer.pilot_dark`; so a radius too small to catch photons is not
    mistaken for darkness). At confidence 1 - beta each disc's expected photon count per pass is
    then below -ln(beta) / passes (Poisson), and the image is black to that confidence. An error
    target would never be met, so the loop stops with ``no_light`` instead of running forever."""
    if r.options.no_image:                     # sensors only: no light reaches any sensor point
        return r.sensors.dark
    prog = r.progressive               # two sums, not the whole state (device sums: ppm_cl/progressive.py)
    return not prog.any_nonzero("s_count") and not prog.any_nonzero("direct_sum") and r.pilot_dark


def verdict(r: Renderer, reason: str) -> str:
    """One line on what the stop means: the error reached, not converged (and why), or no light."""
    o = r.options
    if reason == "no_light":
        if o.no_image:
            return (f"no light reaches the sensors: {r.state.passes} passes of {o.photons_per_pass} photons put no "
                    f"photon near any sensor point and no light is seen from one")
        return (f"no light reaches what the camera sees: {r.state.passes} passes of {o.photons_per_pass} photons "
                f"put no photon at any hitpoint and no emitter is in view")
    if reason == "non_finite":
        return (f"stopped: {r.log[-1]['non_finite']}; that pass was dropped and the outputs hold the "
                f"{r.state.passes} passes before it")
    sensors = o.target == "sensors"
    if not r.log or ("error" not in r.log[-1] and not sensors) or (sensors and "error" not in r.log[-1].get("sensors", {})):
        return "no error estimate"
    rec = r.log[-1]
    if sensors:
        n = rec["sensors"]["points"]
        kind = (f"simultaneous ({o.simultaneous}) bound over all {n} sensor points on the" if o.metric == "simultaneous"
                else f"{o.metric} over {n} sensor points of the per-point bound on the")
    else:
        kind = "upper limit of the mean actual" if o.target == "mean-error" else f"{o.metric} bound on the"
    what = f"{kind} {'relative ' if o.relative else ''}error {outputs.target_value(rec, o):.4g} " \
           f"at {o.confidence:.0%} confidence"
    flagged = outputs.target_flagged(rec, o)
    if flagged > o.max_flagged:
        flags = (f"{flagged:.0%} of the {'sensor points' if sensors else 'pixels'} are flagged (the bound's "
                 f"assumptions fail there; more than max_flagged = {o.max_flagged:.0%})")
        if o.error is None:
            return f"{what}; {flags}: not to be trusted there"
        return f"not converged: {flags}, {what} not to be trusted"
    if o.error is not None and reason != "error":
        return f"not converged: {what} above the target {o.error:.4g}"
    return what


class OutputLock:
    """An exclusive ``flock`` on ``NAME.exr.lock`` for as long as a render writes that output set:
    a second render to the same set is refused at once, and a killed render's lock goes with it."""

    def __init__(self, path: Path):
        self.path, self._fd = Path(path), None

    def __enter__(self):
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(self._fd)
            self._fd = None
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputError(f"{self.path.with_suffix('')}: another render is writing this output set "
                                  f"(it holds {self.path}); choose another -o or wait for it") from None
            raise
        return self

    def __exit__(self, *exc):
        if self._fd is not None:
            try:
                self.path.unlink(missing_ok=True)
            finally:
                os.close(self._fd)
                self._fd = None


def load_reference(path: str | os.PathLike, width: int, height: int) -> np.ndarray:
    """A linear RGB reference image (H, W, 3) from an EXR written like ours; the size must match."""
    path = Path(path)
    if path.suffix.lower() != ".exr":
        raise OutputError(f"--reference {path}: must be a linear OpenEXR image (a PNG or other 8-bit file is "
                          f"display-encoded, so errors against it mean nothing)")
    layers, _ = read_exr(path, required=("rgb",))
    ref = layers["rgb"].astype(np.float64)
    if ref.shape[:2] != (height, width):
        raise OutputError(f"--reference {path}: is {ref.shape[1]}x{ref.shape[0]}, the render {width}x{height}")
    return ref


def _open_log(r: Renderer, path: Path, append: bool) -> JsonlLog:
    """The run log; on resume the lines past the checkpoint (a crash between checkpoints) go."""
    if append and path.is_file():
        recs = read_jsonl(path)
        if any(rec.get("pass", 0) > r.state.passes for rec in recs):
            with JsonlLog(path) as fresh:
                for rec in recs:
                    if "header" in rec or rec.get("pass", 0) <= r.state.passes:
                        fresh.write(rec)
    log = JsonlLog(path, append=append)
    if not append or path.stat().st_size == 0:
        log.write({"header": outputs.metadata(r)})
    return log


def _progress_bar(r: Renderer, enabled: bool):
    """A tqdm bar (a stand-in that shows nothing when not ``enabled``, sparing tqdm's import); with
    an error target each record also gets the predicted stop (``prediction``)."""
    o = r.options
    if enabled:
        from tqdm import tqdm
        bar = tqdm(total=o.pass_cap if math.isfinite(o.pass_cap) else None, initial=r.state.passes, unit="pass",
                   dynamic_ncols=True)
    else:
        bar = _NoBar(r.state.passes)
    level = r.sensors.record_level if r.sensors is not None else None
    predictor = outputs.stop_predictor(o, level) if o.error is not None else None

    def update(rend, rec):
        bar.update(rec.get("pass", bar.n + 1) - bar.n)        # a cluster's record is a block
        if rec.get("estimate_skipped"):                        # no estimate this pass: the last one stays shown
            return
        err = outputs.target_value(rec, o)
        post = {"err": f"{err:.3g}" if err == err else "-"}
        if "sensors" in rec and o.target != "sensors":         # the sensors' error beside the image's
            v = rec["sensors"].get("error", {}).get(o.metric if o.metric in METRICS else "mean")
            post["sensors"] = f"{v:.3g}" if v is not None and v == v else "-"
        flagged = outputs.target_flagged(rec, o)
        if flagged > o.max_flagged:
            post["flagged"] = f"{flagged:.0%}>{o.max_flagged:.0%}"   # the target cannot count as met
        if predictor is not None:
            post["target"] = f"{o.error:.3g}"
            pred = predictor.predict(outputs.predictor_records(rend.log, o))
            rec["prediction"] = pred.as_dict()
            if pred.ok:
                post["stop"] = pred.describe().removeprefix("stop ~ ")
        bar.set_postfix(post)
    return bar, update


class _NoBar:
    """What a disabled tqdm bar does: nothing (its ``n`` stays at ``initial``, as tqdm's does)."""

    def __init__(self, initial: int):
        self.n = initial

    def update(self, n=1):
        pass

    def set_postfix(self, *a, **kw):
        pass

    def close(self):
        pass


def write_outputs(r: Renderer, files: OutputSet, reason: str) -> tuple[dict, dict]:
    """EXR (+ JSON sidecar), PNG and checkpoint, each on its own, and every sensor's CSV, JSON and
    PNG (:mod:`.sensor_report`); without the image (``no_image``) the JSON holds the metadata and
    the sensors' summaries, and there is no EXR or image PNG. Returns (written, failed).

    The EXR, PNG and checkpoint are written concurrently, one thread each (zlib, OpenImageIO and
    the file writes release the GIL: 0.45 -> 0.25 s at 512x384 on 2 cores, docs/performance.md);
    each still succeeds or fails on its own, and the result lists them in the same order. The
    checkpoint, the longest (0.23 s at 512x384) and the one that needs no image layers, starts
    first, while this thread computes the layers (0.05-0.1 s). With the device's partial sums
    pending (``device_sums``) the checkpoint is written first, on its own, and the partial sums are
    then added into the float64 ones (what a read-back would add), so that the layers do not need a
    copy of every sum (~65 MB at 512x384: the peak RSS of a render)."""
    meta = {**outputs.metadata(r), "stop_reason": reason}
    if r.sensors is not None:
        meta["sensor_summaries"] = {s.name: r.sensors.summary(k) for k, s in enumerate(r.sensor_set.sensors)}
    written, failed = {}, {}
    w2, f2 = {}, {}
    prog = r.progressive
    with ThreadPoolExecutor(2 if r.options.no_image else 3) as pool:
        if prog.device_sums is not None and prog.device_sums.pending:
            # the checkpoint first, with the device's partial sums apart (a resume continues bit for
            # bit); then they are added into the float64 sums, so the outputs read those and no
            # copy of all the sums is made (the same values: a flush adds what a read-back adds)
            checkpoint = Future()
            try:
                checkpoint.set_result(ckpt.save(r, files.checkpoint))
            except (FilmError, OSError, ValueError, OverflowError) as err:
                checkpoint.set_exception(err)
            prog.flush()
        else:
            checkpoint = pool.submit(ckpt.save, r, files.checkpoint)
        if r.options.no_image:
            from .film import _write_text_atomic, _dumps
            futures = {"json": pool.submit(_write_text_atomic, files.json, _dumps(meta, indent=2) + "\n"),
                       "checkpoint": checkpoint}
        else:
            layers = outputs.layers(r)      # float32 (the estimate's float64 arrays are gone before the writes)
            futures = {"exr": pool.submit(write_exr, files.exr, layers, meta),
                       "png": pool.submit(write_png, files.png, layers["rgb"], exposure=r.options.exposure),  # = r.image()
                       "checkpoint": checkpoint}
        if r.sensors is not None:            # meanwhile, here: the sensors' reports (matplotlib holds the GIL)
            from . import sensor_report
            w2, f2 = sensor_report.write(r.sensors, sensor_report.sensor_paths(sensor_report.stem_of(files),
                                                                              r.sensor_set.names()))
        for name, fut in futures.items():
            try:
                fut.result()
                written[name] = getattr(files, name)
            except (FilmError, OSError, ValueError, OverflowError) as err:
                failed[name] = f"{getattr(files, name)}: {getattr(err, 'strerror', None) or err}"
    if "exr" in written:
        written["json"] = files.json
    written.update(w2)
    failed.update(f2)
    return written, failed


def run(r: Renderer, output: str | os.PathLike | OutputSet | None = None, *, checkpoint=None, reference=None,
        progress: bool = False, handle_signals: bool = False, resumed: bool = False) -> RenderResult:
    """Run ``r`` to its stop and, with ``output``, write the whole output set (see the module
    docstring); ``reference`` (an EXR path or an (H, W, 3) array) adds the actual error to the log."""
    files = output if isinstance(output, OutputSet) or output is None else OutputSet.for_output(output, checkpoint)
    if reference is not None and not isinstance(reference, np.ndarray):
        reference = load_reference(reference, r.width, r.height)
    written, failed = {}, {}
    if files is None:
        reason = loop(r, handle_signals=handle_signals, on_pass=_with_reference(None, reference))
    else:
        files.check()
        if r.sensors is not None:
            from . import sensor_report
            sensor_report.check_paths(sensor_report.sensor_paths(sensor_report.stem_of(files), r.sensor_set.names()))
        with OutputLock(files.lock):
            log = _open_log(r, files.jsonl, append=resumed)
            bar, show = _progress_bar(r, progress)

            def on_pass(rend, rec):
                show(rend, rec)
                log.write(rec)
            try:
                reason = loop(r, on_pass=_with_reference(on_pass, reference), checkpoint=files.checkpoint,
                              handle_signals=handle_signals)
            finally:
                bar.close()
                log.close()
            written, failed = write_outputs(r, files, reason)
            written["jsonl"] = files.jsonl
    est = r.estimate()
    return RenderResult(r.image(est), est, r.log, reason, r.state.passes, r.state.emitted, r.elapsed,
                        outputs.metadata(r), verdict(r, reason), written, failed, r.sensors)


def _with_reference(on_pass, reference):
    if reference is None:
        return on_pass

    def add_actual(rend, rec):
        if "error" in rec:
            rec["actual"] = outputs.actual_error(rend.estimate(luminance_only=True), reference)
        if on_pass:
            on_pass(rend, rec)
    return add_actual


def render(scene, output: str | os.PathLike | None = None, device=None, *, checkpoint=None, reference=None,
           progress: bool = False, handle_signals: bool = False, cluster=None, **options) -> RenderResult:
    """Render ``scene`` (a path or a :class:`~ppm_cl.scene.types.Scene`) and return the image and
    its error estimate; with ``output`` (``NAME`` or ``NAME.exr``) write what the CLI writes.
    ``cluster`` (``"local:N"``, ``"tcp://HOST:PORT"`` or a ``distributed.Client``): run the passes
    in blocks on a Dask cluster (:mod:`.cluster`)."""
    if cluster is not None:
        from . import cluster as dist
        return dist.render(scene, output, device, cluster=cluster, checkpoint=checkpoint, reference=reference,
                           progress=progress, handle_signals=handle_signals, **options)
    files = OutputSet.for_output(output, checkpoint) if output is not None else None
    if files is not None:
        files.check()                                  # before the scene's BVH and the pilot pass
    return run(Renderer(scene, None, device, **options), files, reference=reference, progress=progress,
               handle_signals=handle_signals)


def resume(path: str | os.PathLike, output: str | os.PathLike | None = None, device=None, *, checkpoint=None,
           reference=None, progress: bool = False, handle_signals: bool = False, allow_changed_scene: bool = False,
           cluster=None, **options) -> RenderResult:
    """Continue the checkpoint at ``path`` (``options``: only those that may change on resume);
    ``cluster`` as in :func:`render` (any cluster: the checkpoint does not record one)."""
    if cluster is not None:
        from . import cluster as dist
        return dist.resume(path, output, device, cluster=cluster, checkpoint=checkpoint, reference=reference,
                           progress=progress, handle_signals=handle_signals,
                           allow_changed_scene=allow_changed_scene, **options)
    files = OutputSet.for_output(output, checkpoint) if output is not None else None
    if files is not None:
        files.check()
    r = ckpt.load(path, device=device, allow_changed_scene=allow_changed_scene, **options)
    return run(r, files, reference=reference, progress=progress, handle_signals=handle_signals, resumed=True)


__all__ = ["RenderResult", "loop", "run", "render", "resume", "write_outputs", "OutputLock", "PpmClError"]

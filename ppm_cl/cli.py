"""The command line: ``ppm-cl devices | render | plot``. It parses and calls; the work is in
:mod:`.run` (render, resume), :mod:`.device` (devices) and :mod:`.plot` (plot). The render
options' flags are generated from the option table (:mod:`.options`)."""
from __future__ import annotations

import argparse
import sys

from .options import OptionError, add_arguments


def cmd_devices(args) -> int:
    from .device import describe, list_devices, select_devices
    devs = list_devices()
    if not devs:
        print("no OpenCL platform found", file=sys.stderr)
        return 1
    try:
        default = select_devices("")[0][1]
    except Exception:  # noqa: BLE001
        default = None
    last = None
    for pi, di, p, d in devs:
        if pi != last:
            print(f"platform {pi}: {p.name.strip()} ({p.version.strip()})")
            last = pi
        info = describe(p, d)
        mark = "  (default)" if default is not None and d.int_ptr == default.int_ptr else ""
        print(f"  {pi}:{di}  {info['device']}  [{info['device_type']}, {info['compute_units']} CU, "
              f"{info['global_mem_bytes'] >> 20} MiB]  {info['device_version']}{mark}")
    return 0


RUN_ARGS = ("output", "scene", "resume", "device", "checkpoint", "reference", "quiet", "allow_changed_scene", "func",
            "command", "cluster")


def _show_loading() -> None:
    """Mesh loading and the BVH build report to stderr (they can take half a minute)."""
    import logging
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(logging.Formatter("ppm-cl: %(message)s"))
    log = logging.getLogger("ppm_cl.scene")
    log.setLevel(logging.INFO)
    log.addHandler(h)
    log.propagate = False


def cmd_render(args) -> int:
    from . import run
    if not args.quiet:
        _show_loading()
    options = {k: v for k, v in vars(args).items() if k not in RUN_ARGS}
    common = dict(device=args.device, checkpoint=args.checkpoint, reference=args.reference,
                  progress=not args.quiet, handle_signals=True, cluster=args.cluster)
    if args.resume:
        if args.scene is not None:
            raise OptionError(f"--resume {args.resume} continues the checkpoint's own scene; "
                             f"leave out the scene argument ({args.scene})")
        res = run.resume(args.resume, args.output, **common, allow_changed_scene=args.allow_changed_scene, **options)
    else:
        if args.scene is None:
            raise OptionError("render: a SCENE is needed (or --resume CHECKPOINT)")
        res = run.render(args.scene, args.output, **common, **options)
    wrote = ", ".join(str(p) for p in res.files.values())
    print(f"{res.stop_reason}: {res.passes} passes, {res.photons} photons, {res.seconds:.1f} s; {res.verdict} "
          f"-> {wrote}", file=sys.stderr)
    for name, why in res.failed.items():
        print(f"ppm-cl: could not write the {name}: {why}", file=sys.stderr)
    if res.stop_reason.startswith("interrupted"):
        ck = res.files.get("checkpoint")
        print(f"interrupted by {res.stop_reason.split(':')[1]}: resume with "
              f"`ppm-cl render --resume {ck} -o {res.files.get('exr')}"
              f"{' --cluster ' + str(args.cluster) if args.cluster else ''}`", file=sys.stderr)
        return 130 if res.stop_reason.endswith("SIGINT") else 143
    return 1 if res.failed else 0


def cmd_plot(args) -> int:
    from .plot import plot_log
    out = plot_log(args.log, args.output, reference=args.reference, probes=args.probe)
    print(out)
    return 0


def _probe(s: str):
    from .options import check_value
    return check_value("probes", [s], "--probe")[0]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ppm-cl", description="Progressive photon mapping on OpenCL with error bounds")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("devices", help="list OpenCL platforms and devices")
    d.set_defaults(func=cmd_devices)

    r = sub.add_parser("render", help="render a scene",
                       description="Render a scene. Options come from the defaults, then the scene file's [render] "
                                   "table, then these flags.")
    r.add_argument("scene", nargs="?", help="scene .toml")
    r.add_argument("-o", "--output", required=True,
                   help="NAME or NAME.exr: writes NAME.exr, NAME.json, NAME.png, NAME.jsonl and NAME.ckpt.npz")
    r.add_argument("--device", help="pocl, P:D, all, a name substring (default: $PPM_CL_DEVICE or PoCL CPU)")
    r.add_argument("--cluster", metavar="local:N|tcp://HOST:PORT",
                   help="run the passes in blocks on a Dask cluster: N worker processes on this machine, or an "
                        "existing scheduler (--device is then the host's device, for the pilot pass; docs/distributed.md)")
    r.add_argument("--resume", metavar="CHECKPOINT", help="continue from a checkpoint")
    r.add_argument("--allow-changed-scene", action="store_true",
                   help="with --resume: continue although the scene file or a file it loads changed")
    r.add_argument("--checkpoint", help="checkpoint path (default NAME.ckpt.npz)")
    r.add_argument("--reference", help="reference EXR (linear, same size): the log gets the actual error per pass")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_arguments(r)
    r.set_defaults(func=cmd_render)

    pl = sub.add_parser("plot", help="plot a render log: estimated (and actual) error against photons")
    pl.add_argument("log")
    pl.add_argument("-o", "--output", help="PNG (default NAME-error.png beside NAME.jsonl)")
    pl.add_argument("--reference")
    pl.add_argument("--probe", type=_probe, action="append", metavar="X,Y")
    pl.set_defaults(func=cmd_plot)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from .errors import PpmClError
    try:
        return args.func(args)
    except KeyboardInterrupt:  # before the pass loop installed its handler, or after it ended
        print("ppm-cl: interrupted (outside the pass loop: nothing new to save)", file=sys.stderr)
        return 130
    except (PpmClError, ValueError) as err:
        print(f"ppm-cl: {err}", file=sys.stderr)
        return 2
    except OSError as err:       # an I/O error the checks before the render could not foresee
        print(f"ppm-cl: {err.filename or ''}: {err.strerror or err}", file=sys.stderr)
        return 1


def exit_now(code) -> None:
    """End the process with ``code`` (``main``'s return value) once all is out, skipping the
    interpreter's teardown: what ``sys.exit`` would do up to the point where only freeing is left.
    Every output is closed by then (written atomically, the checkpoint fsynced, the output lock
    released: :func:`ppm_cl.run.run`), so the teardown, which frees the modules' objects, the
    OpenCL buffers and context and PoCL's threads one by one, changes nothing on disk; it took
    50-140 ms after a 1-pass smallppm render here, 5-30 ms with this (docs/performance.md,
    start-up). As ``Py_FinalizeEx`` does first, the atexit handlers run (logging's flush, weakref
    finalizers, tempfile clean-ups, coverage) and stdout and stderr are flushed (an error there,
    a closed pipe, raises as it would at a normal exit); a non-daemon thread still running (none
    of ppm-cl's) gets the normal exit, which waits for it."""
    import atexit
    import os
    import threading
    code = 0 if code is None else code if isinstance(code, int) else 1
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        sys.exit(code)
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def entry() -> None:
    """The ``ppm-cl`` command and ``python -m ppm_cl.cli``: :func:`main`, then :func:`exit_now`."""
    exit_now(main())


if __name__ == "__main__":
    entry()

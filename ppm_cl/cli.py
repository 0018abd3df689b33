"""The command line: ``ppm-cl devices | render | plot``."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from tqdm import tqdm


def _resolution(s: str):
    try:
        w, h = (int(v) for v in s.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"resolution {s!r}: expected WxH, e.g. 512x384") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise argparse.ArgumentTypeError(f"resolution {s!r}: each side must be 1..16384")
    return w, h


def _non_negative(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"{s!r}: expected a whole number >= 0")
    return v


def _probe(s: str):
    try:
        x, y = (int(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"probe {s!r}: expected X,Y pixel coordinates") from None
    return x, y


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


def _outputs(out: Path):
    return out, out.with_suffix(".png"), out.with_suffix(".jsonl"), out.with_suffix(".ckpt.npz")


def cmd_render(args) -> int:
    import numpy as np

    from .film import JsonlLog, read_exr, write_exr, write_png
    from .render import Renderer, RenderOptions

    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)      # the README's `-o out/x.exr` on a fresh clone
    exr, png, log_path, ckpt = _outputs(out)
    if args.checkpoint:
        ckpt = Path(args.checkpoint)
    overrides = {k: getattr(args, k) for k in (
        "passes", "photons_per_pass", "max_time", "mode", "radius_schedule", "alpha", "alpha_laplacian",
        "kernel", "laplacian_kernel", "radius", "seed", "confidence", "error", "metric", "channel",
        "min_passes") if getattr(args, k) is not None}
    if args.relative:
        overrides["relative"] = True
    if args.probe:
        overrides["probes"] = args.probe
    if args.resume:
        r = Renderer.resume(args.resume, device=args.device, **overrides)
    else:
        if args.scene is None:
            raise SystemExit("ppm-cl render: a SCENE is needed (or --resume CHECKPOINT)")
        if args.resolution:
            overrides["resolution"] = args.resolution
        r = Renderer(args.scene, RenderOptions(**overrides), args.device)
    if args.reference:
        layers, _ = read_exr(args.reference, required=("rgb",))
        r.reference = layers["rgb"].astype(np.float64)
    o = r.options
    if args.resume and log_path.is_file():
        # after a crash between checkpoints the log is ahead of the checkpoint: drop what it will redo
        from .film import read_jsonl
        recs = read_jsonl(log_path)
        if any(rec.get("pass", 0) > r.state.passes for rec in recs):
            with JsonlLog(log_path) as fresh:
                for rec in recs:
                    if "header" in rec or rec.get("pass", 0) <= r.state.passes:
                        fresh.write(rec)
    log = JsonlLog(log_path, append=bool(args.resume))
    if not args.resume or log_path.stat().st_size == 0:
        log.write({"header": r.metadata()})
    bar = tqdm(total=o.pass_cap if math.isfinite(o.pass_cap) else None, initial=r.state.passes, unit="pass", disable=args.quiet, dynamic_ncols=True)

    def on_pass(rend, rec):
        log.write(rec)
        bar.update(1)
        err = rec["error"][o.metric]
        post = {"err": f"{err:.3g}" if err == err else "-"}
        if o.error is not None:
            post["target"] = f"{o.error:.3g}"
            eta = rend.predicted_seconds(o.error)
            if eta is not None:
                post["eta"] = f"{eta:.0f}s"
        bar.set_postfix(post)

    reason = r.run(on_pass=on_pass, checkpoint=ckpt, checkpoint_every=args.checkpoint_every,
                   handle_signals=True)
    bar.close()
    log.close()
    est = r.estimate()
    meta = {**r.metadata(), "stop_reason": reason}
    write_exr(exr, r.layers(est), meta)
    write_png(png, r.image(est), exposure=args.exposure)
    r.save_checkpoint(ckpt)
    err = r.current_error(est)
    print(f"{reason}: {r.state.passes} passes, {r.state.emitted} photons, {r.elapsed:.1f} s, "
          f"estimated {o.metric} {'relative ' if o.relative else ''}error {err:.4g} "
          f"at {o.confidence:.0%} confidence -> {exr}, {png}, {log_path}, checkpoint {ckpt}", file=sys.stderr)
    if reason.startswith("interrupted"):
        print(f"interrupted by {reason.split(':')[1]}: resume with `ppm-cl render --resume {ckpt} -o {exr}`",
              file=sys.stderr)
        return 130 if reason.endswith("SIGINT") else 143
    return 0


def cmd_plot(args) -> int:
    from .plot import plot_log
    out = plot_log(args.log, args.output, reference=args.reference, probes=args.probe)
    print(out)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ppm-cl", description="Progressive photon mapping on OpenCL with error bounds")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("devices", help="list OpenCL platforms and devices")
    d.set_defaults(func=cmd_devices)

    r = sub.add_parser("render", help="render a scene")
    r.add_argument("scene", nargs="?", help="scene .toml")
    r.add_argument("-o", "--output", required=True, help="output .exr (a .png, .json, .jsonl and .ckpt.npz go beside it)")
    r.add_argument("--passes", type=int, help="cap on passes (default 64; no cap with --error)")
    r.add_argument("--photons-per-pass", type=int)
    r.add_argument("--max-time", type=float, help="cap in seconds")
    r.add_argument("--resolution", type=_resolution, help="WxH, overrides the scene")
    r.add_argument("--mode", choices=["ppm", "sppm"])
    r.add_argument("--radius-schedule", choices=["ppm", "pppm"])
    r.add_argument("--alpha", type=float)
    r.add_argument("--alpha-laplacian", type=float)
    r.add_argument("--kernel", help="radiance kernel: box, epanechnikov, biweight, triweight, smoothstep")
    r.add_argument("--laplacian-kernel", help="biweight, triweight or smoothstep")
    r.add_argument("--radius", type=float, help="initial radius in scene units")
    r.add_argument("--seed", type=int)
    r.add_argument("--device", help="pocl, P:D, all, a name substring (default: $PPM_CL_DEVICE or PoCL CPU)")
    r.add_argument("--error", type=float, help="stop when the estimated image error reaches this")
    r.add_argument("--relative", action="store_true", help="error relative to each pixel's radiance")
    r.add_argument("--metric", choices=["mean", "median", "p95", "max"], help="image aggregate (default mean)")
    r.add_argument("--channel", choices=["luminance", "rgb"], help="per-pixel error of (default) luminance or the worst RGB channel")
    r.add_argument("--confidence", type=float, help="1 - beta of the bound (default 0.9)")
    r.add_argument("--min-passes", type=int)
    r.add_argument("--probe", type=_probe, action="append", help="X,Y pixel logged every pass (repeatable)")
    r.add_argument("--reference", help="reference EXR: the log gets the actual error per pass")
    r.add_argument("--exposure", type=float, default=0.0, help="PNG exposure in stops")
    r.add_argument("--resume", help="continue from a checkpoint")
    r.add_argument("--checkpoint", help="checkpoint path (default OUT.ckpt.npz)")
    r.add_argument("--checkpoint-every", type=_non_negative, default=8, help="passes between checkpoints (0: only at the end)")
    r.add_argument("-q", "--quiet", action="store_true")
    r.set_defaults(func=cmd_render)

    pl = sub.add_parser("plot", help="plot a render log: estimated (and actual) error against photons")
    pl.add_argument("log")
    pl.add_argument("-o", "--output")
    pl.add_argument("--reference")
    pl.add_argument("--probe", type=_probe, action="append")
    pl.set_defaults(func=cmd_plot)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from .device import DeviceError
    from .film import FilmError
    from .scene.format import SceneError
    try:
        return args.func(args)
    except KeyboardInterrupt:  # before the pass loop installed its handler, or after it ended
        print("ppm-cl: interrupted (outside the pass loop: nothing new to save)", file=sys.stderr)
        return 130
    except (SceneError, DeviceError, FilmError, ValueError) as err:
        print(f"ppm-cl: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # PlotError and friends name their file
        print(f"ppm-cl: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

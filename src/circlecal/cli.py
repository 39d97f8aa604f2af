"""The ``circlecal`` command line: argument parsing and printing over the public API
(:mod:`circlecal.api` and the result objects' methods). No mathematics here.

Error contract (docs/FORMATS.md): bad input prints one line ``circlecal: error: ...`` to
stderr, exits non-zero, prints no traceback and leaves no partial output file.

Exit status: 0 success, 1 bad input, 2 usage, 70 internal error, 71 the worker processes
failed (``--jobs 1`` runs without them), 130 Ctrl-C, 128 + N a termination signal N
(SIGTERM 143, SIGHUP 129): each ends the worker processes and their server first.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from .errors import CirclecalError, InputError, WorkerError

EXIT_USAGE = 2
EXIT_INPUT = 1
EXIT_INTERNAL = 70
EXIT_WORKERS = 71  # sysexits' EX_OSERR: the worker processes failed, not the input
MODELS = ("auto", "pinhole", "radial2", "brown5", "rational8", "fisheye")
CENTER_METHODS = ("exact", "conic-center", "tangent", "homography", "pole-polar")


class _Help(argparse.HelpFormatter):
    """Every option's help shows its default, when it has one worth showing."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if "default" in text or default is None or default is False or \
                default == argparse.SUPPRESS or not action.option_strings:
            return text
        return f"{text} (default: {default})"


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line, as the contract requires, and every option's
    help shows its default."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        raise _UsageError(message)


class _UsageError(Exception):
    pass


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    """``n`` comma-separated finite numbers."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"{what} must be {n} comma-separated numbers, not {text!r}") from None
    if len(vals) != n or not all(v - v == 0 for v in vals):  # v - v is NaN for inf and NaN
        raise InputError(f"{what} must be {n} comma-separated finite numbers, not {text!r}")
    return vals


def _names(text: str | None) -> tuple[str, ...]:
    return tuple(n.strip() for n in text.split(",") if n.strip()) if text else ()


def _guard(outputs, inputs) -> None:
    """Refuse before any work: an output over an input, two outputs on one path, an output
    that cannot be written (:func:`circlecal.io.check_outputs`)."""
    from .io import check_outputs

    check_outputs(outputs, inputs)


def _progress(args):
    from .progress import Progress

    return Progress(getattr(args, "quiet", False))


def _calibrate_and_save(args, work) -> tuple:
    """Run ``work(progress)`` under the progress bar and save its result to ``args.output``
    (``args.format``); returns (result, format written, seconds)."""
    progress = _progress(args)
    t0 = time.perf_counter()
    try:
        res = work(progress)
        fmt = res.save(args.output, args.format)
    finally:
        progress.close()
    return res, fmt, time.perf_counter() - t0


# ---------------------------------------------------------------------- target, render
def cmd_target(args) -> int:
    from .api import as_target
    from .io import check_suffix

    _guard([args.output], [args.target])
    check_suffix(args.output, (".svg", ".pdf"), "a printable target")
    target = as_target(args.target)
    target.save(args.output)
    print(f"wrote {args.output} ({target.name}, {len(target)} circles, 1:1 mm scale)")
    return 0


def cmd_render(args) -> int:
    from .api import as_camera, as_target, render
    from .simulate.render import check_render_outputs
    from .simulate.surroundings import framed_board

    _guard([args.output, args.truth], [args.target, args.camera, args.pose])
    check_render_outputs(args.output, args.truth)
    target, camera = as_target(args.target), as_camera(args.camera)
    surroundings = None
    if args.board_margin is not None:
        surroundings = framed_board(target, args.board_margin, args.frame, args.rim,
                                    args.surround)
    elif args.frame or args.rim:
        raise InputError("--frame and --rim need --board-margin (where the board ends)")
    t0 = time.perf_counter()
    shot = render(target, camera, args.pose, surroundings=surroundings,
                  warp=_floats(args.warp, 2, "--warp") if args.warp else None,
                  supersample=args.supersample, psf_sigma=args.blur, paper=args.paper,
                  ink=args.ink, gradient=_floats(args.gradient, 2, "--gradient"),
                  vignetting=args.vignetting, read_noise=args.noise,
                  electrons_per_level=args.electrons, gamma=args.gamma, bit_depth=args.bits,
                  seed=args.seed, motion_blur=_floats(args.motion_blur, 2, "--motion-blur"),
                  jpeg_quality=args.jpeg, glare=_floats(args.glare, 4, "--glare"))
    if not (shot.coverage > 0).any():
        print("circlecal: warning: no part of the target is in view", file=sys.stderr)
    shot.save(args.output, target, camera, args.truth)
    vis = [c["visibility"] for c in shot.truth]
    print(f"wrote {args.output} ({camera.width}x{camera.height}, "
          f"{time.perf_counter() - t0:.2f} s); circles fully visible: "
          f"{vis.count('full')}/{len(vis)}")
    return 0


# ---------------------------------------------------------------------- detect
def cmd_detect(args) -> int:
    from pathlib import Path

    from .api import as_camera, as_target, detect
    from .io import json_dumps

    target, camera = as_target(args.target), as_camera(args.camera)
    if args.method == "pole-polar" and camera is None:
        print("circlecal: warning: pole-polar without --camera ignores lens distortion",
              file=sys.stderr)
    det = detect(args.image, target, camera, args.method)
    doc = det.to_document(target, Path(args.image).name, camera)
    if args.json:
        sys.stdout.write(json_dumps(doc))
        return 0
    print(f"{args.image}: {len(det.ids)}/{len(target)} circles of {target.name} found; "
          f"method {det.centers.method} ({det.centers.detail})")
    _print_circles(doc["circles"], any("center_problem_mm" in c for c in doc["circles"]))
    missing = [i for i in target.ids if i not in det.ids]
    if missing:
        print("not found: " + ", ".join(missing))
    return 0


def _print_circles(circles: list[dict], problem_frame: bool) -> None:
    head = f"{'id':>6}  {'centre x':>10} {'centre y':>10}   {'ellipse x':>10} {'ellipse y':>10}" \
           f"  {'fit rms':>8}  edge pts"
    print(head + ("   problem frame (mm)" if problem_frame else ""))
    for rec in circles:
        c, e = rec["center_px"], rec["ellipse"]["center_px"]
        line = (f"{rec['id']:>6}  {c[0]:10.3f} {c[1]:10.3f}   {e[0]:10.3f} {e[1]:10.3f}  "
                f"{rec['fit_rms_px']:8.4f}  {rec['edge_points']:8d}")
        if problem_frame:
            m = rec["center_problem_mm"]
            line += f"   ({m[0]:.3f}, {m[1]:.3f}, {m[2]:.3f})"
        print(line)


# ---------------------------------------------------------------------- calibrate
def cmd_calibrate(args) -> int:
    from .api import calibrate

    options = {"model": args.model, "fix": _names(args.fix), "free_skew": args.free_skew,
               "tie_fxfy": args.fx_equals_fy, "focal": args.focal,
               "principal_point": _floats(args.principal_point, 2, "--principal-point")
               if args.principal_point else None, "centers": args.centers,
               "loss": args.loss, "f_scale": args.f_scale,
               "outlier_sigma": None if args.keep_outliers else args.outlier_sigma,
               "global_search": args.global_search, "board": args.board}
    from .exports import format_for

    _guard([args.output], [*args.images, args.target])
    # the output's format, like every check that needs no image, before the slow part
    format_for(args.output, args.format)
    cal, fmt, seconds = _calibrate_and_save(args, lambda progress: calibrate(
        args.images, args.target, strict=args.strict, holdout=args.holdout,
        cross_validate=args.cross_validate, jobs=args.jobs, progress=progress, **options))
    _print_calibration(cal, seconds)
    sel = cal.model_selection
    if sel is not None:
        if sel.requested == "auto":
            print(f"model chosen by held-out evidence ({sel.folds}-fold over views): "
                  f"{sel.reason}")
        if sel.board:
            print(f"board model by the same folds: {sel.board_reason}")
        print("  " + sel.table().replace("\n", "\n  "))
    for w in cal.warnings:
        print(f"  warning: {w}")
    print(f"wrote {args.output} ({fmt})")
    return 0


def _print_calibration(cal, seconds: float) -> None:
    c = cal.camera
    print(f"calibrated {c.model} from {len(cal.views)} views ({sum(len(i) for i in cal.ids)} "
          f"centres) in {seconds:.1f} s; RMS {cal.rms_px:.4f} px; "
          f"initialisation: {cal.init}; {cal.rounds} bias-free rounds")
    for name, value in zip(("fx", "fy", "cx", "cy", "skew"), c.intrinsics[:5]):
        sd = cal.std.get(name)
        print(f"  {name:>4} = {value:12.4f}" + (f" +- {sd:.4f}" if sd is not None else
                                                "   (fixed)"))
    for name, value in zip(("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"), c.dist):
        sd = cal.std.get(name)
        if sd is not None or value != 0:
            print(f"  {name:>4} = {value:12.6f}" + (f" +- {sd:.6f}" if sd is not None else
                                                    "   (fixed)"))
    print("  per-view RMS px: " + ", ".join(f"{v}={r:.4f}" for v, r in
                                            zip(cal.views, cal.view_rms())))
    _print_uncertainty(cal)
    if cal.dropped:
        print("  outliers dropped: " + ", ".join(f"{i}:{c_}({e:.2f} px)"
                                                 for i, c_, e in cal.dropped))
    _print_skipped(cal.skipped, cal.skipped_reasons)
    if cal.duplicates:
        print("  counted once (the same view as an earlier image): "
              + ", ".join(f"{a} = {b}" for a, b in cal.duplicates))
    if cal.board is not None:
        print(f"  board shape: {cal.board.summary()}")
    if cal.holdout is not None:
        h = cal.holdout
        print(f"  leave-{len(h.left_out)}-out ({', '.join(h.left_out)}): model difference "
              f"RMS {h.rms_px:.4f} px, max {h.max_px:.4f} px; expected RMS "
              + ", ".join(f"{v:.4f} px from the {k}" for k, v in h.expected_px.items()))
    if cal.cross_validation is not None:
        print("  " + cal.cross_validation.table().replace("\n", "\n  "))


def _add_checks(c) -> None:
    """calibrate's checks of its own result: --holdout and --cross-validate."""
    c.add_argument("--holdout", type=int, default=0,
                   help="also refit without K random views and report the model difference")
    c.add_argument("--cross-validate", action="store_true",
                   help="also calibrate two halves of the views (balanced in pose) with the "
                        "chosen model and board, and print how far their lens maps differ "
                        "against the difference each projection sigma predicts (8 views or "
                        "more)")


def _print_uncertainty(cal) -> None:
    """The projection sigma by the covariance and, where it ran, the jackknife's (else why
    it did not run)."""
    unc = cal.uncertainty_summary()
    print(f"  projection 1-sigma at the centre {unc.center_px:.4f} px, worst corner "
          f"{unc.worst_corner_px:.4f} px (covariance: independent pixel noise)")
    if cal.jackknife is not None:
        j = cal.jackknife
        print(f"  projection 1-sigma at the centre {j.center_px:.4f} px, worst corner "
              f"{j.worst_corner_px:.4f} px (jackknife over {j.groups} groups of views: holds "
              "under residuals correlated within views; trusted)")
    elif cal.jackknife_missing:
        print(f"  jackknife not run: {cal.jackknife_missing} (the covariance's sigma is the "
              "only one)")


def _print_skipped(names: list[str], reasons: list) -> None:
    """The images left out of a calibration, each with its reason (a file older than the
    reasons names them only)."""
    if reasons:
        n = len(reasons)
        print(f"  skipped {n} image{'s' if n != 1 else ''} (the target cannot be identified; "
              "--strict refuses them):")
        for s in reasons:
            print(f"    {s.image}: {s.reason}")
    elif names:
        print("  skipped: " + ", ".join(names))


# ---------------------------------------------------------------------- stereo
def cmd_stereo(args) -> int:
    from .api import calibrate_rig
    from .exports import stereo_format_for

    _guard([args.output], [*args.left, *args.right, args.target, args.left_camera,
                           args.right_camera])
    stereo_format_for(args.output, args.format)
    res, fmt, seconds = _calibrate_and_save(args, lambda progress: calibrate_rig(
        args.left, args.right, args.target, left_camera=args.left_camera,
        right_camera=args.right_camera, method=args.method,
        hold_intrinsics=args.hold_intrinsics, model=args.model, fix=_names(args.fix),
        centers=args.centers, board=args.board, strict=args.strict, jobs=args.jobs,
        progress=progress))
    _print_rig(res, seconds)
    print(f"wrote {args.output} ({fmt})")
    return 0


def _print_rig(res, seconds: float) -> None:
    rig = res.rig
    print(f"rig calibrated ({res.method}) from {len(res.views)} view pairs in {seconds:.1f} s; "
          f"RMS {res.rms_px:.4f} px; {res.rounds} bias-free rounds")
    rv = res.rotation_vector_deg
    print(f"  R: rotation {res.rotation_deg:.4f} deg about "
          f"({rv[0]:.4f}, {rv[1]:.4f}, {rv[2]:.4f}) deg-vector, std {res.rotation_std_deg:.5f} "
          "deg")
    sd = res.translation_std_mm
    print(f"  T: ({rig.T[0]:.4f}, {rig.T[1]:.4f}, {rig.T[2]:.4f}) mm, std "
          f"({sd[0]:.4f}, {sd[1]:.4f}, {sd[2]:.4f}) mm; baseline {res.baseline_mm:.4f} mm")
    for name, why in res.failed.items():
        print(f"  {name}: {why}")
    for name, (deg, mm) in res.differences().items():
        print(f"  {name}: differs by {deg:.5f} deg and {mm:.4f} mm")
    for n in res.notes:
        print("  " + n)


def cmd_rig(args) -> int:
    from pathlib import Path

    from .api import as_camera, calibrate_rig, camera_names, image_files
    from .exports import (
        EXPORT_MODELS,
        check_export_camera,
        check_export_options,
        mrcal_file,
        rig_format_for,
    )
    from .names import check_camera_names

    # names and references are checked here, before any image is read
    # (every field a name as typed: an empty one or one with spaces is refused, not dropped)
    names = check_camera_names(tuple(args.names.split(","))) if args.names is not None else \
        camera_names(args.camera)
    if len(names) != len(args.camera):
        raise InputError(f"--names gives {len(names)} names for {len(args.camera)} cameras")
    fmt = rig_format_for(args.output, args.format)
    out = Path(args.output)
    outputs = ([mrcal_file(out, n) for n in names] if fmt == "mrcal" and out.is_dir()
               else [args.output])
    models = _camera_files(args.camera_file, names)
    # what the export cannot hold is refused before any image is read; auto chooses among
    # the models it can
    check_export_options(fmt, args.model, _names(args.fix))
    for k, path in models.items():
        check_export_camera(fmt, names[k], as_camera(path))
    inputs = [f for spec in args.camera for f in image_files(spec)]
    _guard(outputs, [*inputs, args.target, *models.values()])
    res, fmt, seconds = _calibrate_and_save(args, lambda progress: calibrate_rig(
        args.camera, args.target, names=names, camera_models=models or None,
        model=args.model, fix=_names(args.fix), centers=args.centers, board=args.board,
        hold_intrinsics=args.hold_intrinsics, strict=args.strict, jobs=args.jobs,
        progress=progress, candidates=EXPORT_MODELS.get(fmt)))
    _print_multirig(res, seconds)
    print(f"wrote {args.output} ({fmt})")
    return 0


def _camera_files(items, names) -> dict:
    """``--camera-file CAMERA=FILE`` items as {0-based position: FILE}, each camera once."""
    from .names import camera_reference

    models = {}
    for item in items or []:
        key, _, path = item.partition("=")
        if not path:
            raise InputError(f"--camera-file takes CAMERA=FILE (a camera's name or number), "
                             f"not {item!r}")
        k = camera_reference(key, names)
        if k in models:
            raise InputError(f"camera {names[k]} is given two --camera-file files")
        models[k] = path
    return models


def _print_multirig(res, seconds: float) -> None:
    print(f"rig of {len(res.names)} cameras calibrated from {len(res.moments)} moments in "
          f"{seconds:.1f} s; RMS {res.rms_px:.4f} px; {res.rounds} bias-free rounds")
    print(f"  {'camera':<10} {'model':<9} {'size':>9} {'views':>5} {'RMS px':>7}   "
          f"{'position mm (reference frame)':>32}   {'sd mm':>22}  sd rot deg")
    rms, pos, sd = res.camera_rms_px(), res.positions_mm, res.position_std_mm
    for c, (name, cam) in enumerate(zip(res.names, res.cameras)):
        views = sum(1 for cc, _ in res.observations if cc == c)
        print(f"  {name:<10} {cam.model:<9} {cam.width:>4}x{cam.height:<4} {views:>5} "
              f"{rms[c]:7.4f}   ({pos[c, 0]:9.3f}, {pos[c, 1]:9.3f}, {pos[c, 2]:9.3f})   "
              f"({sd[c, 0]:.4f}, {sd[c, 1]:.4f}, {sd[c, 2]:.4f})  {res.rotation_std_deg[c]:.5f}")
    tree = ", ".join(f"{res.names[c]} via {res.names[int(p)]}"
                     for c, p in enumerate(res.graph.parent) if p >= 0)
    print("  linked: " + tree)
    for n in res.notes:
        print("  " + n)


# ---------------------------------------------------------------------- locate, rectify
def _view_arguments(args, rig) -> dict:
    """The pixels of ``--view CAMERA=X,Y``: camera position -> [(x, y)]."""
    from .names import camera_reference

    pixels = {}
    for item in args.view:
        name, _, xy = item.partition("=")
        if not xy:
            raise InputError(f"--view takes CAMERA=X,Y, not {item!r}")
        c = camera_reference(name, rig.names)
        if c in pixels:
            raise InputError(f"camera {rig.names[c]} is given twice")
        pixels[c] = [_floats(xy, 2, f"--view {name}")]
    return pixels


def _locate_views(args, rig) -> int:
    """locate with a pixel per camera (``--view NAME=X,Y``, any rig file) or a CSV of x,y per
    camera (a rig/2 file)."""
    from .io import json_dumps, read_view_pixels
    from .triangulate import check_on_image, view_pixels

    if args.csv:
        read = read_view_pixels(args.csv, rig.names)
        px, rows = read.pixels, [str(n) for n in read.lines]
    else:
        px, rows = view_pixels(rig, _view_arguments(args, rig)), None
    check_on_image(rig.cameras, rig.names, px, rows)
    res = rig.triangulate(px, args.sigma_px)
    res.check_supported(args.allow_inconsistent, rows)
    if args.json:
        sys.stdout.write(json_dumps(res.to_document(px, args.sigma_px)))
        return 0
    if rows is None:
        _print_view_point(res, rig.names, args.sigma_px)
        return 0
    print(f"{'row':>5} {'X mm':>11} {'Y mm':>11} {'Z mm':>11}   {'sd X':>7} {'sd Y':>7} "
          f"{'sd Z':>7}   residual px " + " / ".join(rig.names) + f"   ({rig.names[0]} "
          f"camera frame, sigma {args.sigma_px} px; sd from {res.uncertainty})")
    for k, row in enumerate(rows):
        x, sd = res.points[k], res.std[k]
        resid = " / ".join("-" if r != r else f"{r:.4f}" for r in res.residuals_px[k])  # NaN
        flags = ([f"outlier {res.outlier[k]} left out"] if res.outlier[k] else []) + \
            ([f"INCONSISTENT (chi2 {res.chi2[k]:.4g} > {res.chi2_limit[k]:.4g})"]
             if res.inconsistent[k] else []) + \
            (["NOT TRIANGULATED: seen by fewer than two cameras"] if res.views[k] == 0 else [])
        print(f"{row:>5} {x[0]:11.4f} {x[1]:11.4f} {x[2]:11.4f}   {sd[0]:7.4f} {sd[1]:7.4f} "
              f"{sd[2]:7.4f}   {resid}" + ("   " + "; ".join(flags) if flags else ""))
    return 0


def _print_view_point(res, names, sigma_px) -> None:
    x, sd = res.points[0], res.std[0]
    print(f"point ({x[0]:.4f}, {x[1]:.4f}, {x[2]:.4f}) mm, sd ({sd[0]:.4f}, {sd[1]:.4f}, "
          f"{sd[2]:.4f}) mm ({names[0]} camera frame, sigma {sigma_px} px), from "
          f"{res.views[0]} views; sd from {res.uncertainty}")
    for c in range(len(names)):
        if res.residuals_px[0, c] != res.residuals_px[0, c]:  # NaN: not seen by this camera
            continue
        flag = "  outlier, left out" if res.outlier[0] == names[c] else ""
        print(f"  {names[c]:<10} residual {res.residuals_px[0, c]:.4f} px{flag}")
    if res.inconsistent[0]:
        print(f"  INCONSISTENT, given by --allow-inconsistent: {res.inconsistency(0)}; check "
              "the pixels' correspondence")


def cmd_locate(args) -> int:
    from .api import load_any_rig
    from .io import json_dumps, read_pixel_pairs
    from .triangulate import MultiRig, check_on_image

    if args.view and (args.csv or args.left or args.right):
        raise InputError("give --view CAMERA=X,Y per camera, or --left/--right/--csv, "
                         "not both")
    if args.csv and (args.left or args.right):
        raise InputError("give --left X,Y and --right X,Y, or --csv FILE, not both")
    if not (args.view or args.csv or (args.left and args.right)):
        raise InputError("give --left X,Y and --right X,Y, --view CAMERA=X,Y per camera, or "
                         "--csv FILE")
    rig = load_any_rig(args.rig)
    if args.view or isinstance(rig, MultiRig):
        if args.left or args.right:
            raise InputError("--left/--right need a circlecal.rig/1 file; give --view "
                             "CAMERA=X,Y per camera")
        return _locate_views(args, rig if isinstance(rig, MultiRig) else
                             MultiRig.from_rig(rig))
    if args.csv:
        pairs = read_pixel_pairs(args.csv)
        left, right, rows = pairs.left, pairs.right, [str(n) for n in pairs.lines]
    else:
        left, right = [_floats(args.left, 2, "--left")], [_floats(args.right, 2, "--right")]
        rows = ["-"]
    check_on_image([rig.left, rig.right], ["left", "right"], [left, right],
                   rows if args.csv else None)
    res = rig.triangulate(left, right, args.sigma_px)
    res.check_supported(args.allow_inconsistent, rows if args.csv else None)
    if args.json:
        sys.stdout.write(json_dumps(res.to_document(left, right, args.sigma_px)))
    else:
        _print_located(res, rows, args.sigma_px)
    return 0


def _print_located(res, rows: list[str], sigma_px: float) -> None:
    """The table of points located from pixel pairs (rig/1)."""
    print(f"{'row':>5} {'X mm':>11} {'Y mm':>11} {'Z mm':>11}   {'sd X':>7} {'sd Y':>7} "
          f"{'sd Z':>7}   reproj L/R px   (left camera frame, sigma {sigma_px} px; sd "
          f"from {res.uncertainty})")
    for k, (row, x, sd, el, er) in enumerate(zip(rows, res.points, res.std,
                                                 res.reprojection_left,
                                                 res.reprojection_right)):
        flag = f"   INCONSISTENT (chi2 {res.chi2[k]:.4g} > {res.chi2_limit[k]:.4g})" \
            if res.inconsistent[k] else ""
        print(f"{row:>5} {x[0]:11.4f} {x[1]:11.4f} {x[2]:11.4f}   {sd[0]:7.4f} {sd[1]:7.4f} "
              f"{sd[2]:7.4f}   {el:.4f} / {er:.4f}{flag}")


def cmd_rectify(args) -> int:
    from pathlib import Path

    from .api import load_rig
    from .triangulate import save_rectification

    out = Path(args.out)
    _guard([out / "rectify_maps.npz", *[out / f"rectified_{side}.png" for side, img in
                                        (("left", args.left), ("right", args.right)) if img]],
           [args.rig, args.left, args.right])
    files = save_rectification(load_rig(args.rig), args.out, args.left, args.right)
    print("wrote " + ", ".join(str(p) for p in files))
    return 0


# ---------------------------------------------------------------------- study, report, demo
def cmd_study(args) -> int:
    from pathlib import Path

    from .simulate.studies import STUDIES, run_studies, write_studies

    names = _names(args.only)
    if args.only is not None and not names:
        raise InputError("--only names no study; studies are " + ", ".join(STUDIES))
    _guard([Path(args.out) / f"{n}.{ext}" for n in names or STUDIES for ext in ("csv", "png")
            if n in STUDIES], [])
    progress = _progress(args)
    t0 = time.perf_counter()
    try:
        studies = run_studies(names or None, seed=args.seed, quick=args.quick,
                              progress=progress, jobs=args.jobs)
    finally:
        progress.close()
    files = write_studies(studies, args.out)
    for st in studies:
        print(f"{st.name}: {st.title}")
        for n in st.notes:
            print(f"  {n}")
    print(f"wrote {len(files)} files to {args.out} in {time.perf_counter() - t0:.1f} s (seed "
          f"{args.seed})")
    return 0


def cmd_report(args) -> int:
    from pathlib import Path

    from .io import check_suffix
    from .report.reports import REPORT_EXTENSIONS, write_report

    output = args.output or str(Path(args.input).with_suffix(".html"))
    _guard([output], [args.input, args.left, args.right])
    check_suffix(output, REPORT_EXTENSIONS, "the report (HTML)")
    print(f"wrote {write_report(args.input, output, args.left, args.right)}")
    return 0


def cmd_demo(args) -> int:
    from .demo import run_demo
    from .io import output_folder

    out = output_folder(args.out)
    progress = _progress(args)
    try:
        run = run_demo(out, args.seed, args.full, progress)
    finally:
        progress.close()
    _print_demo(run, out)
    return 0


def _print_demo(run, out) -> None:
    from .demo import task4_table

    print("circlecal demo: the origin problem (CUMCM 2008 A), f = 1577 px, 1024x768")
    print(f"pose solved from the published tangent centres: distance "
          f"{run.scene.distance_mm:.1f} mm, fit RMS {run.scene.pose.rms_px:.3f} px")
    print(f"\n{run.truth}\n")
    print("bias = ellipse centre - true image of the circle centre (what a conic-centre "
          "method gets wrong)\n")
    print(run.detection)
    print("\nthe problem's own image (0-based px; published values converted from 1-based):")
    print(run.real.table)
    for n in run.real.notes:
        print(f"  {n}")
    print("\ntask 4: a second camera (f = 1577 px) 150 mm to the right sees the target once")
    print(task4_table(run.task4))
    print("\ntask 3: validation studies")
    for st in run.studies:
        for n in st.notes:
            print(f"  [{st.name}] {n}")
    print(f"\nreport: {out / 'index.html'} ({len(run.files)} files in {out}, "
          f"{run.timings['total']:.1f} s)")


# ---------------------------------------------------------------------- parsers
def _add_strict(p) -> None:
    p.add_argument("--strict", action="store_true",
                   help="an image where the target cannot be identified (absent, only partly "
                        "visible and ambiguous, or refused by the identification) is an error; "
                        "by default it is left out and named with its reason, and the "
                        "calibration goes on when enough views remain (an unreadable image "
                        "is an error either way)")


def _add_jobs_quiet(p) -> None:
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes for detection (default: all cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _parser_target(sub) -> None:
    t = sub.add_parser("target", help="write a printable target (SVG or PDF, 1:1 scale)",
                       description="Write a printable target at exact 1:1 millimetre scale, "
                                   "with its name and a 50 mm scale bar.")
    t.add_argument("target", help="built-in name (cumcm2008) or a YAML/JSON target file")
    t.add_argument("-o", "--output", required=True, help="output FILE.svg or FILE.pdf")
    t.set_defaults(func=cmd_target)


def _parser_render(sub) -> None:
    r = sub.add_parser("render", help="render a target seen by a camera, with ground truth",
                       description="Render a target seen by a camera at a pose (supersampled "
                                   "through the lens model), and optionally write the ground "
                                   "truth of every circle (TRUTH.json, circlecal.truth/1).")
    r.add_argument("--target", required=True, help="built-in name or target file")
    r.add_argument("--camera", required=True, help="CAMERA.json (circlecal.camera/1)")
    r.add_argument("--pose", required=True,
                   help="POSE.json: {R, t} (X_cam = R X_target + t, mm) or a look-at "
                        "{distance (mm), tilt, tilt_axis, roll (degrees), look_at [x, y] mm}")
    r.add_argument("-o", "--output", required=True, help="output image (.png, .tif)")
    r.add_argument("--truth", help="output TRUTH.json")
    for flag, default, text in (
            ("--blur", 0.0, "Gaussian PSF sigma, px"),
            ("--noise", 0.0, "read noise sigma, grey levels"),
            ("--electrons", 0.0, "photo-electrons per grey level for shot noise (0: none)"),
            ("--vignetting", 0.0, "fractional fall-off at the corners"),
            ("--gamma", 1.0, "output gamma"),
            ("--paper", 220.0, "paper grey level (8-bit scale)"),
            ("--ink", 30.0, "ink grey level (8-bit scale)"),
            ("--surround", 15.0, "grey level beyond the board (8-bit scale; a dark room)"),
            ("--frame", 0.0, "a printed ink frame this many mm wide inside the board's edge"),
            ("--rim", 0.0, "a bright band this many mm wide just outside the board")):
        r.add_argument(flag, type=float, default=default, help=text)
    r.add_argument("--gradient", default="0,0",
                   help="illumination gradient GX,GY: fractional change across width, height")
    r.add_argument("--bits", type=int, choices=(8, 16), default=8, help="bit depth")
    r.add_argument("--supersample", type=int, default=16, help="samples per pixel side")
    r.add_argument("--seed", type=int, default=0, help="noise seed")
    r.add_argument("--motion-blur", default="0,0",
                   help="linear motion during the exposure: LENGTH_PX,ANGLE_DEG")
    r.add_argument("--jpeg", type=int, default=None,
                   help="compress the 8-bit image at this JPEG quality (1-100) first")
    r.add_argument("--glare", default="0,0,0,0", help="a glare spot X,Y,SIGMA,LEVEL")
    r.add_argument("--board-margin", type=float, default=None,
                   help="the board ends this many mm beyond the circles (else: endless paper)")
    r.add_argument("--warp", help="bend the board: WX,WY mm, the paraboloid z = WX (1 - u^2) "
                                  "+ WY (1 - v^2) over the circles (u, v in -1..1)")
    r.set_defaults(func=cmd_render)


def _parser_detect(sub) -> None:
    d = sub.add_parser("detect", help="find the target's circles and their centre images",
                       description="Detect the target's circles with sub-pixel edges, "
                                   "identify them, and estimate the image of each circle's "
                                   "centre (not the ellipse centre, unless --method "
                                   "conic-center). --json prints circlecal.detection/1.")
    d.add_argument("image", help="input image (any format OpenCV reads)")
    d.add_argument("--target", required=True, help="built-in name or target file")
    d.add_argument("--camera", help="CAMERA.json; edge points are undistorted first (and for "
                                    "cumcm2008 centres are also given in the problem's frame, "
                                    "mm)")
    d.add_argument("--method", default="exact", choices=CENTER_METHODS,
                   help="centre estimator (default exact: the most accurate available)")
    d.add_argument("--json", action="store_true", help="print one JSON document")
    d.set_defaults(func=cmd_detect)


def _parser_calibrate(sub) -> None:
    c = sub.add_parser("calibrate", help="calibrate one camera from images of the target",
                       description="Calibrate one camera: detect the target in every image, "
                                   "initialise by Zhang's closed form, and bundle-adjust with "
                                   "bias-free circle observations (recomputed from the edge "
                                   "points under the current model each round).")
    c.add_argument("images", nargs="+", help="input images (one camera, one size)")
    c.add_argument("--target", required=True, help="built-in name or target file")
    c.add_argument("-o", "--output", required=True,
                   help="CAMERA.json (circlecal.camera/1), or .yaml (OpenCV)")
    c.add_argument("--format", choices=("json", "opencv", "ros"),
                   help="output format (default: by extension); ros = camera_info YAML")
    c.add_argument("--model", default="auto", choices=MODELS,
                   help="lens model; auto: the one that predicts left-out views best (k-fold "
                        "over views, the simplest within one standard error)")
    c.add_argument("--fix", help="comma-separated parameters to hold, e.g. k3,p1,p2 "
                                 "(names: fx fy cx cy skew k1..k6)")
    c.add_argument("--free-skew", action="store_true", help="estimate the skew too")
    c.add_argument("--fx-equals-fy", action="store_true", help="one focal length")
    c.add_argument("--focal", type=float, help="known focal length, px (fixed)")
    c.add_argument("--principal-point", help="known principal point X,Y, px (fixed)")
    c.add_argument("--centers", default="exact", choices=("exact", "conic-center"),
                   help="circle observations: exact (bias-free, default) or conic-center")
    c.add_argument("--loss", default="linear", choices=("linear", "soft_l1", "huber", "cauchy"),
                   help="robust loss of the adjustment")
    c.add_argument("--f-scale", type=float, default=1.0, help="robust loss scale, px")
    c.add_argument("--outlier-sigma", type=float, default=5.0,
                   help="drop centres beyond this many robust sigmas (default 5)")
    c.add_argument("--keep-outliers", action="store_true", help="drop nothing")
    _add_checks(c)
    c.add_argument("--global", dest="global_search", action="store_true",
                   help="initialise by differential evolution instead of the closed form")
    _add_board(c)
    _add_strict(c)
    c.add_argument("--skip-missing", action="store_true",
                   help="no effect, kept for old scripts: leaving out images where the target "
                        "cannot be identified is now the default (see --strict)")
    _add_jobs_quiet(c)
    c.set_defaults(func=cmd_calibrate)


def _add_board(p) -> None:
    p.add_argument("--board", default="auto", choices=("auto", "flat", "warp", "free"),
                   help="the board's shape, estimated with the lens: warp (a paraboloid along "
                        "x and y), free (one height per circle) or flat; auto: chosen by "
                        "held-out views (free judged from 10 views, warp from 6; fewer: flat)")


def _parser_stereo(sub) -> None:
    s = sub.add_parser("stereo", help="calibrate a two-camera rig",
                       description="Calibrate the relative pose of two cameras (X_right = R "
                                   "X_left + T) from image pairs of the target: joint bundle "
                                   "adjustment (default), with composition of per-camera poses "
                                   "and the essential matrix reported beside it.")
    s.add_argument("--left", nargs="+", required=True, help="left images")
    s.add_argument("--right", nargs="+", required=True, help="right images, same order")
    s.add_argument("--target", required=True, help="built-in name or target file")
    s.add_argument("-o", "--output", required=True, help="RIG.json, or .yaml (OpenCV)")
    s.add_argument("--format", choices=("json", "opencv"), help="output format")
    s.add_argument("--left-camera", help="left CAMERA.json (else calibrated from its images)")
    s.add_argument("--right-camera", help="right CAMERA.json (else calibrated)")
    s.add_argument("--model", default="auto", choices=MODELS,
                   help="lens model when the cameras are calibrated here (auto: chosen by "
                        "held-out evidence)")
    s.add_argument("--fix", help="parameters to hold in mono calibration, e.g. k3")
    s.add_argument("--method", default="joint", choices=("joint", "composition", "essential"))
    s.add_argument("--hold-intrinsics", action="store_true",
                   help="hold both cameras' intrinsics at their mono values (default: refine "
                        "them in the joint adjustment, which also makes the rig's standard "
                        "deviations include their uncertainty)")
    s.add_argument("--centers", default="exact", choices=("exact", "conic-center"),
                   help="circle observations, in the mono calibrations and the rig")
    _add_board(s)
    _add_strict(s)
    _add_jobs_quiet(s)
    s.set_defaults(func=cmd_stereo)


def _parser_locate(sub) -> None:
    lo = sub.add_parser("locate", help="3-D points from a pixel in each camera",
                        description="Triangulate raw (distorted) pixel pairs with a calibrated "
                                    "rig (optimal: Lindstrom's niter2 correction; linear DLT "
                                    "as fallback). Points are in the left camera's frame, mm. "
                                    "With --view CAMERA=X,Y per camera (any rig file): the "
                                    "maximum-likelihood point from 2..N views, in the "
                                    "reference camera's frame, with the calibration's "
                                    "uncertainty in its sigma.")
    lo.add_argument("rig", help="RIG.json (circlecal.rig/1, or rig/2 with --view or --csv)")
    lo.add_argument("--view", action="append", metavar="CAMERA=X,Y",
                    help="a pixel in one camera (its name or number, from 1), repeated for 2..N "
                         "cameras: the maximum-likelihood point, each view's residual, an "
                         "outlier view named")
    lo.add_argument("--left", help="left pixel X,Y")
    lo.add_argument("--right", help="right pixel X,Y")
    lo.add_argument("--csv", help="CSV file of points instead, one per row: xl,yl,xr,yr for "
                                  "a rig/1 file; for a rig/2 file x,y of each camera in the "
                                  "rig's order (x_<cam1>,y_<cam1>,x_<cam2>,y_<cam2>,...), "
                                  "both fields empty where a camera did not see the point; "
                                  "an optional header line, # comments. Prints per point its "
                                  "CSV line, X Y Z and their sd (mm), and each camera's "
                                  "reprojection residual (px; - where unseen), then any flag "
                                  "(outlier left out, INCONSISTENT)")
    lo.add_argument("--sigma-px", type=float, default=0.05,
                    help="pixel noise for the point covariance and the consistency test "
                         "(default 0.05)")
    lo.add_argument("--allow-inconsistent", action="store_true",
                    help="give a point whose views disagree beyond the noise anyway, flagged "
                         "INCONSISTENT in text and \"inconsistent\": true in JSON (by "
                         "default it is refused: the chi2 of its reprojection residuals at "
                         "--sigma-px above the 99.9 %% point of chi2 with 2N-3 degrees of "
                         "freedom, N views). A pixel off its image or a point beyond the "
                         "rig's reach (100x its largest baseline from every camera) is "
                         "refused either way")
    lo.add_argument("--json", action="store_true", help="print one JSON document")
    lo.set_defaults(func=cmd_locate)


def _parser_rig(sub) -> None:
    r = sub.add_parser("rig", help="calibrate a rig of 2 to 16 cameras",
                       description="Calibrate every camera from its own images (or take its "
                                   "CAMERA.json), link the cameras through the moments they "
                                   "share, then adjust all intrinsics, extrinsics and board "
                                   "poses jointly with bias-free centres. Extrinsics: "
                                   "X_cam = R X_ref + T (mm), the first camera the reference.")
    r.add_argument("--camera", action="append", required=True, metavar="DIR_OR_GLOB",
                   help="one camera's images (a folder or a quoted glob), repeated per camera "
                        "in order; images of the same file name are one moment")
    r.add_argument("--target", required=True, help="built-in name or target file")
    r.add_argument("-o", "--output", required=True,
                   help="RIG.json (circlecal.rig/2), .yaml (OpenCV, or --format kalibr), or a "
                        "folder with --format mrcal")
    r.add_argument("--format", choices=("json", "opencv", "kalibr", "mrcal"),
                   help="output format (default by extension)")
    r.add_argument("--names", help="comma-separated camera names, each 1 to 32 letters, "
                                   "digits, _ or -, starting with a letter or _, distinct "
                                   "(default: the folders' names where they are such, else "
                                   "cam0, cam1, ...)")
    r.add_argument("--camera-file", action="append", metavar="CAMERA=FILE",
                   help="a camera's CAMERA.json (by name or number from 1) instead of its own "
                        "calibration, repeated")
    r.add_argument("--model", default="auto", choices=MODELS,
                   help="lens model of the cameras calibrated here (auto: chosen by held-out "
                        "evidence per camera)")
    r.add_argument("--fix", help="parameters to hold, e.g. k3")
    r.add_argument("--hold-intrinsics", action="store_true",
                   help="hold every camera's intrinsics in the joint adjustment")
    r.add_argument("--centers", default="exact", choices=("exact", "conic-center"),
                   help="circle observations")
    _add_board(r)
    _add_strict(r)
    _add_jobs_quiet(r)
    r.set_defaults(func=cmd_rig)


def _parser_rectify(sub) -> None:
    rc = sub.add_parser("rectify", help="rectification maps of a rig",
                        description="Write stereo rectification maps (NPZ) and, when images "
                                    "are given, the rectified images.")
    rc.add_argument("rig", help="RIG.json")
    rc.add_argument("-o", "--out", required=True, help="output folder")
    rc.add_argument("--left", help="a left image to rectify")
    rc.add_argument("--right", help="a right image to rectify")
    rc.set_defaults(func=cmd_rectify)


def _parser_study(sub) -> None:
    sd = sub.add_parser("study", help="run the validation studies (task 3) on the renderer",
                        description="Run the validation studies of the seeds and our own "
                                    "(distance, tilts a and b, seed 000's conjecture, noise "
                                    "Monte Carlo, number of feature points, lens distortion, "
                                    "blur); each writes a PNG plot and a CSV.")
    sd.add_argument("-o", "--out", default=".", help="output folder (default .)")
    sd.add_argument("--only", help="comma-separated study names (default all): distance, "
                                   "tilt_a, tilt_b, conjecture, noise, features, lens, blur")
    sd.add_argument("--seed", type=int, default=0, help="seed (reproducible numbers)")
    sd.add_argument("--quick", action="store_true", help="coarser grids, fewer trials")
    _add_jobs_quiet(sd)
    sd.set_defaults(func=cmd_study)


def _parser_report(sub) -> None:
    rp = sub.add_parser("report", help="HTML report of a CAMERA.json or RIG.json",
                        description="Write an HTML report with embedded plots: residual "
                                    "vectors, heat map, distortion field, coverage, parameters, "
                                    "projection uncertainty; for a rig, the epipolar error and "
                                    "(with images) the rectified pair.")
    rp.add_argument("input", help="CAMERA.json or RIG.json")
    rp.add_argument("-o", "--output", help="report.html (default: beside the input)")
    rp.add_argument("--left", help="a left image (rig reports)")
    rp.add_argument("--right", help="a right image (rig reports)")
    rp.set_defaults(func=cmd_report)


def _parser_demo(sub) -> None:
    d = sub.add_parser("demo", help="solve the origin problem (CUMCM 2008 A) end to end",
                       description="Solve the origin problem's four tasks on a rendered scene "
                                   "and on the problem's own image (shipped with circlecal), "
                                   "and write an HTML report, DIR/index.html.")
    d.add_argument("--out", default="demo_out", help="output folder (default demo_out)")
    d.add_argument("--full", action="store_true", help="full study grids (slower)")
    d.add_argument("--seed", type=int, default=0, help="seed of the studies")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=cmd_demo)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="circlecal",
                description="Bias-free camera calibration and binocular positioning from "
                            "planar circle targets. Units: mm and degrees; pixels (x, y) = "
                            "(column, row) with the top-left pixel centre at (0, 0).")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for add in (_parser_target, _parser_render, _parser_detect, _parser_calibrate,
                _parser_stereo, _parser_rig, _parser_locate, _parser_rectify, _parser_study,
                _parser_report, _parser_demo):
        add(sub)
    return p


# ---------------------------------------------------------------------- main
#: Options whose value is comma-separated numbers (X,Y and the like), which may start with a
#: minus sign.
_XY_OPTIONS = ("--left", "--right", "--principal-point", "--gradient", "--motion-blur",
               "--glare")


def _glue_negative_values(argv: list[str]) -> list[str]:
    """``--left -5000,240`` as ``--left=-5000,240``: argparse would take the value for an
    option because it starts with a minus sign."""
    out, k = [], 0
    while k < len(argv):
        a = argv[k]
        if a in _XY_OPTIONS and k + 1 < len(argv) and argv[k + 1][:1] == "-" and \
                argv[k + 1][1:2].isdigit() | (argv[k + 1][1:2] == "."):
            out.append(f"{a}={argv[k + 1]}")
            k += 2
            continue
        out.append(a)
        k += 1
    return out


def _process_environment() -> None:
    """Settings for this process and its workers, made before numpy and cv2 load (a user's
    own settings stand)."""
    # OpenCV logs decoder warnings to stderr; the command line reports every failure itself
    # as one line, so its log is off for the process (and its workers)
    os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")
    # the numerical core's matrices are small: BLAS threads would only spin against the
    # worker processes
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


class _Terminated(KeyboardInterrupt):
    """A termination signal (SIGTERM, SIGHUP), raised where the program runs: it takes the
    path of Ctrl-C, which ends the worker processes on its way out."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _on_termination(signum, frame) -> None:
    import signal

    for sig in _termination_signals():  # a second signal must not cut the cleanup short
        signal.signal(sig, signal.SIG_IGN)
    raise _Terminated(signum)


def _termination_signals() -> list:
    """The signals that end a command as Ctrl-C does (by name: not every platform has
    each)."""
    import signal

    return [getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n)]


def _install_signal_handlers() -> dict:
    """Install the termination handlers; returns the previous ones (the main thread only:
    elsewhere signals cannot be caught, and nothing is changed)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, _on_termination) for sig in _termination_signals()}


def _restore_signal_handlers(previous: dict) -> None:
    import signal

    for sig, handler in previous.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def main(argv: list[str] | None = None) -> int:
    _process_environment()
    previous = _install_signal_handlers()
    try:
        return _main(argv)
    finally:
        _restore_signal_handlers(previous)


def _main(argv: list[str] | None) -> int:
    argv = _glue_negative_values(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    debug = "--debug" in argv
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_USAGE
        return _run(args)
    except _UsageError as exc:
        print(f"circlecal: error: {exc} (see circlecal --help)", file=sys.stderr)
        return EXIT_USAGE
    except WorkerError as exc:
        print(f"circlecal: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_WORKERS
    except CirclecalError as exc:
        print(f"circlecal: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except _Terminated as exc:
        return _terminated(exc.signum)
    except KeyboardInterrupt:
        _end_workers()
        print("circlecal: error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError as exc:
        if _stdout_closed():  # the reader went away (e.g. `| head`): not an error of ours
            return _quiet_exit()
        return _internal_error(exc, debug)
    except MemoryError:
        print("circlecal: error: out of memory (is the input too large?)", file=sys.stderr)
        return EXIT_INPUT
    except (Warning, FloatingPointError, OverflowError, ZeroDivisionError) as exc:
        return _numerical_failure(exc, debug)
    except Exception as exc:  # a bug: still one line, unless --debug
        if type(exc).__name__ == "LinAlgError":  # numpy's, without importing numpy here
            return _numerical_failure(exc, debug)
        return _internal_error(exc, debug)


def _internal_error(exc: BaseException, debug: bool) -> int:
    if debug:
        raise exc
    print(f"circlecal: error: internal error: {type(exc).__name__}: {_one_line(exc)} "
          "(rerun with --debug for details)", file=sys.stderr)
    return EXIT_INTERNAL


def _end_workers() -> None:
    """End the worker processes and their server, if any ran (a signal may come between two
    pools, when only the server is left)."""
    if "circlecal.parallel" in sys.modules:
        sys.modules["circlecal.parallel"].end_workers()


def _terminated(signum: int) -> int:
    """The end of a command stopped by a termination signal: workers ended, one line (if
    stderr still has a reader: after SIGHUP the terminal may be gone), 128 + the signal."""
    import signal

    _end_workers()
    try:
        print(f"circlecal: error: stopped by {signal.Signals(signum).name}", file=sys.stderr)
    except (OSError, ValueError):
        pass
    return 128 + signum


def _stdout_closed() -> bool:
    """Whether standard output is a pipe or socket whose reader went away: only then is a
    BrokenPipeError the quiet end of ``| head``. Any other BrokenPipeError (a pipe of the
    worker processes, of the resource tracker) is a failure to report."""
    import select

    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # replaced by an object without a file
        fd = None
    if fd is not None and hasattr(select, "poll"):
        try:
            poll = select.poll()
            poll.register(fd, select.POLLOUT)
            # a pipe's write end with no reader polls POLLERR; a socket's, POLLHUP
            return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poll.poll(0))
        except (OSError, ValueError):
            pass
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        return True
    except (OSError, ValueError):
        return False
    return False


def _run(args) -> int:
    """Run a command with the numerical core's warnings as errors: an overflow or an invalid
    operation that no code expects stops the command with one line instead of printing a
    warning and carrying NaN into a result. Worker processes inherit the setting."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return args.func(args)


def _numerical_failure(exc: BaseException, debug: bool) -> int:
    """An input beyond what the arithmetic holds (an overflow, a singular system): one line,
    exit 1, as bad input."""
    if debug:
        raise exc
    kind = "overflow or invalid arithmetic" if isinstance(exc, Warning) else "singular system" \
        if type(exc).__name__ == "LinAlgError" else type(exc).__name__
    print(f"circlecal: error: the input leads to a numerical failure ({kind}: "
          f"{_one_line(exc)}); is a value extreme or degenerate?", file=sys.stderr)
    return EXIT_INPUT


def _quiet_exit() -> int:
    try:
        sys.stdout = open(os.devnull, "w")  # keep the exit flush quiet
    except OSError:
        pass
    return 141


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())

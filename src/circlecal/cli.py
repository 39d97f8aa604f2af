"""The ``circlecal`` command line: argument parsing, errors and output. No mathematics here.

Error contract (DESIGN.md): bad input prints one line ``circlecal: error: ...`` to stderr,
exits non-zero, prints no traceback and leaves no partial output file.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from .errors import CirclecalError, InputError
from .progress import Progress

EXIT_USAGE = 2
EXIT_INPUT = 1
EXIT_INTERNAL = 70


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line, as the contract requires."""

    def error(self, message: str):
        raise _UsageError(message)


class _UsageError(Exception):
    pass


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"{what} must be {n} comma-separated numbers, not {text!r}") from None
    if len(vals) != n or not np.all(np.isfinite(vals)):
        raise InputError(f"{what} must be {n} comma-separated finite numbers, not {text!r}")
    return vals


# ---------------------------------------------------------------------- commands
def cmd_target(args) -> int:
    from .io import write_files
    from .targets import load_target, target_pdf, target_svg

    target = load_target(args.target)
    out = Path(args.output)
    ext = out.suffix.lower()
    if ext == ".svg":
        content: bytes | str = target_svg(target)
    elif ext == ".pdf":
        content = target_pdf(target)
    else:
        raise InputError(f"output must end in .svg or .pdf, not {out.name!r}")
    write_files({out: content})
    print(f"wrote {out} ({target.name}, {len(target)} circles, 1:1 mm scale)")
    return 0


def cmd_render(args) -> int:
    from .io import encode_image, json_dumps, read_camera, read_json, write_files
    from .simulate.poses import pose_from_dict
    from .simulate.render import RenderSettings, render
    from .simulate.surroundings import framed_board
    from .targets import load_target

    target = load_target(args.target)
    camera = read_camera(args.camera)
    R, t = pose_from_dict(read_json(args.pose, "pose file"))
    out = Path(args.output)
    if out.suffix.lower() not in (".png", ".tif", ".tiff", ".pgm"):
        raise InputError("the rendered image must be .png, .tif or .pgm (lossless)")
    settings = RenderSettings(
        supersample=args.supersample, psf_sigma=args.blur, paper=args.paper, ink=args.ink,
        gradient=_floats(args.gradient, 2, "--gradient"), vignetting=args.vignetting,
        read_noise=args.noise, electrons_per_level=args.electrons, gamma=args.gamma,
        bit_depth=args.bits, seed=args.seed,
        motion_blur=_floats(args.motion_blur, 2, "--motion-blur"), jpeg_quality=args.jpeg)
    surroundings = None
    if args.board_margin is not None:
        surroundings = framed_board(target, args.board_margin, args.frame, args.rim,
                                    args.surround)
    elif args.frame or args.rim:
        raise InputError("--frame and --rim need --board-margin (where the board ends)")
    t0 = time.perf_counter()
    result = render(target, camera, R, t, settings, surroundings)
    if not np.any(result.coverage > 0):
        print("circlecal: warning: no part of the target is in view", file=sys.stderr)
    outputs: dict = {out: encode_image(result.image, out)}
    if args.truth:
        outputs[Path(args.truth)] = json_dumps(result.truth_document(target, camera, settings))
    write_files(outputs)
    vis = [c["visibility"] for c in result.truth]
    print(f"wrote {out} ({camera.width}x{camera.height}, {time.perf_counter() - t0:.2f} s); "
          f"circles fully visible: {vis.count('full')}/{len(vis)}")
    return 0


def cmd_detect(args) -> int:
    from .detect.pipeline import detect_target, detection_document
    from .io import json_dumps, read_camera, read_image
    from .targets import load_target

    target = load_target(args.target)
    camera = read_camera(args.camera) if args.camera else None
    if args.method == "pole-polar" and camera is None:
        print("circlecal: warning: pole-polar without --camera ignores lens distortion",
              file=sys.stderr)
    img = read_image(args.image)
    det = detect_target(img, target, args.method, camera)
    doc = detection_document(det, target, Path(args.image).name, camera)
    if args.json:
        sys.stdout.write(json_dumps(doc))
        return 0
    missing = [i for i in target.ids if i not in det.ids]
    print(f"{args.image}: {len(det.ids)}/{len(target)} circles of {target.name} found; "
          f"method {det.centers.method} ({det.centers.detail})")
    head = f"{'id':>6}  {'centre x':>10} {'centre y':>10}   {'ellipse x':>10} {'ellipse y':>10}" \
           f"  {'fit rms':>8}  edge pts"
    if camera is not None:
        head += "   problem frame (mm)"
    print(head)
    for rec in doc["circles"]:
        c, e = rec["center_px"], rec["ellipse"]["center_px"]
        line = (f"{rec['id']:>6}  {c[0]:10.3f} {c[1]:10.3f}   {e[0]:10.3f} {e[1]:10.3f}  "
                f"{rec['fit_rms_px']:8.4f}  {rec['edge_points']:8d}")
        if camera is not None:
            m = rec["center_problem_mm"]
            line += f"   ({m[0]:.3f}, {m[1]:.3f}, {m[2]:.3f})"
        print(line)
    if missing:
        print("not found: " + ", ".join(missing))
    return 0


def cmd_demo(args) -> int:
    from .demo import (
        demo_report,
        detection_table,
        origin_scene,
        problem_image_table,
        task4_rig,
        task4_table,
        truth_table,
        write_scene,
    )
    from .io import encode_image, write_files
    from .report import plots
    from .simulate.studies import run_studies

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = Progress(args.quiet)
    timings = {}
    t0 = time.perf_counter()
    try:
        progress("rendering the scene", 0.0)
        scene = origin_scene()
        files = write_scene(scene, out)
        tables = [truth_table(scene), detection_table(scene), problem_image_table()]
        timings["tasks 1-2: render and detect"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        progress("task 4: second camera", 0.1)
        t4 = task4_rig(scene)
        timings["task 4: second camera, rig, triangulation"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        studies = run_studies(seed=args.seed, quick=not args.full,
                              progress=lambda s_, f: progress(s_, 0.2 + 0.75 * f))
        timings["task 3: validation studies"] = time.perf_counter() - t1
        files[out / "cumcm2008_right.png"] = encode_image(t4.right_image, ".png")
        for st in studies:
            files[out / "studies" / f"{st.name}.csv"] = st.csv()
            files[out / "studies" / f"{st.name}.png"] = plots.study_plot(st)
        timings["total"] = time.perf_counter() - t0
        files[out / "index.html"] = demo_report(scene, t4, studies, timings)
        (out / "studies").mkdir(exist_ok=True)
        write_files(files)
    finally:
        progress.close()
    print("circlecal demo: the origin problem (CUMCM 2008 A), f = 1577 px, 1024x768")
    print(f"pose solved from the published tangent centres: distance "
          f"{np.linalg.norm(scene.pose.t):.1f} mm, fit RMS {scene.pose.rms_px:.3f} px")
    print()
    print(tables[0])
    print()
    print("bias = ellipse centre - true image of the circle centre (what a conic-centre "
          "method gets wrong)")
    print()
    print(tables[1])
    if tables[2]:
        print()
        print("the problem's own image (0-based px; published values converted from 1-based):")
        print(tables[2])
    print()
    print("task 4: a second camera (f = 1577 px) 150 mm to the right sees the target once")
    print(task4_table(t4))
    print()
    print("task 3: validation studies")
    for st in studies:
        for n in st.notes:
            print(f"  [{st.name}] {n}")
    print()
    print(f"report: {out / 'index.html'} ({len(files)} files in {out}, "
          f"{timings['total']:.1f} s)")
    return 0


def cmd_study(args) -> int:
    from .io import write_files
    from .report import plots
    from .simulate.studies import run_studies

    out = Path(args.out)
    if not out.is_dir():
        raise InputError(f"output folder {out} does not exist")
    names = _names(args.only) or None
    progress = Progress(args.quiet)
    t0 = time.perf_counter()
    try:
        studies = run_studies(names, seed=args.seed, quick=args.quick, progress=progress,
                              jobs=args.jobs)
    finally:
        progress.close()
    files = {}
    for st in studies:
        files[out / f"{st.name}.csv"] = st.csv()
        files[out / f"{st.name}.png"] = plots.study_plot(st)
    write_files(files)
    for st in studies:
        print(f"{st.name}: {st.title}")
        for n in st.notes:
            print(f"  {n}")
    print(f"wrote {len(files)} files to {out} in {time.perf_counter() - t0:.1f} s (seed "
          f"{args.seed})")
    return 0


def cmd_report(args) -> int:
    from .io import read_image, read_json, write_files
    from .report.reports import camera_report, rig_report

    doc = read_json(args.input, "calibration file")
    schema = doc.get("schema") if isinstance(doc, dict) else None
    if schema == "circlecal.camera/1":
        if args.left or args.right:
            raise InputError("--left/--right images belong to a rig report")
        text = camera_report(doc)
    elif schema == "circlecal.rig/1":
        if bool(args.left) != bool(args.right):
            raise InputError("give both --left and --right images, or neither")
        imgs = (read_image(args.left), read_image(args.right)) if args.left else (None, None)
        text = rig_report(doc, *imgs)
    else:
        raise InputError(f"{args.input} is neither circlecal.camera/1 nor circlecal.rig/1")
    output = args.output or str(Path(args.input).with_suffix(".html"))
    write_files({output: text})
    print(f"wrote {output}")
    return 0


# ---------------------------------------------------------------------- parser
def _names(text: str | None) -> tuple[str, ...]:
    return tuple(n.strip() for n in text.split(",") if n.strip()) if text else ()


def _detect_all(cameras, target, progress, share: float, jobs: int | None = None):
    """Detect the target in every image of every camera, all in one pool of workers.

    ``cameras`` holds one list of image paths per camera. Returns, per camera, (list of
    CalibrationView or None, image size). One camera means one image size: a different size
    is an error.
    """
    from .detect.batch import detect_images

    paths = [p for group in cameras for p in group]
    found = detect_images(paths, target, jobs, lambda label, f: progress(label, share * f))
    out, start = [], 0
    for group in cameras:
        mine = found[start:start + len(group)]
        start += len(group)
        size = mine[0].size if mine else None
        for path, res in zip(group, mine):
            if res.size != size:
                raise InputError(f"{path} is {res.size[0]}x{res.size[1]} but the first image "
                                 f"is {size[0]}x{size[1]}; one camera, one image size")
        out.append(([res.view for res in mine], size))
    return out


def cmd_calibrate(args) -> int:
    from .calibrate.mono import (
        CalibrationOptions,
        calibrate,
        holdout,
        pixel_grid,
        projection_uncertainty,
    )
    from .exports import calibration_document, format_for, opencv_yaml, ros_camera_info
    from .io import json_dumps, write_files
    from .targets import load_target

    fmt = format_for(args.output, args.format)
    target = load_target(args.target)
    pp = _floats(args.principal_point, 2, "--principal-point") if args.principal_point \
        else None
    if args.focal is not None and not (np.isfinite(args.focal) and args.focal > 0):
        raise InputError("--focal must be a positive number of pixels")
    options = CalibrationOptions(
        model=args.model, fix=_names(args.fix), free_skew=args.free_skew,
        tie_fxfy=args.fx_equals_fy, focal=args.focal, principal_point=pp,
        centers=args.centers, loss=args.loss, f_scale=args.f_scale,
        outlier_sigma=None if args.keep_outliers else args.outlier_sigma,
        global_search=args.global_search)
    options.free_names()  # validate before the slow part
    progress = Progress(args.quiet)
    t0 = time.perf_counter()
    try:
        [(found, size)] = _detect_all([args.images], target, progress, 0.5, args.jobs)
        views = [v for v in found if v is not None]
        skipped = [Path(p).name for p, v in zip(args.images, found) if v is None]
        if skipped and not args.skip_missing:
            raise InputError(f"{skipped[0]}: no target in view (--skip-missing skips such "
                             "images)")
        if not views:
            raise InputError("no image shows the target")
        cal = calibrate(views, size[0], size[1], options,
                        lambda label, f: progress(label, 0.5 + 0.5 * f))
        left_out, diff = [], None
        if args.holdout:
            progress("leave-out refit", 0.95)
            left_out, diff = holdout(views, size[0], size[1], args.holdout, options, cal)
    finally:
        progress.close()
    seconds = time.perf_counter() - t0
    probe = np.vstack([[(size[0] - 1) / 2, (size[1] - 1) / 2], pixel_grid(*size, 3, 3)])
    unc = projection_uncertainty(cal, probe)
    grid = pixel_grid(*size, 16, 12)
    extra = {"projection_std_px": {"pixels": grid.tolist(), "shape": [16, 12],
                                   "std_px": projection_uncertainty(cal, grid).tolist()},
             "skipped": skipped}
    if diff is not None:
        extra["holdout"] = {"left_out": left_out, "rms_px": float(np.sqrt(np.nanmean(diff**2))),
                            "max_px": float(np.nanmax(diff))}
    doc = calibration_document(cal, [v.name for v in views], target.name, options, extra)
    if fmt == "json":
        content = json_dumps(doc)
    elif fmt == "opencv":
        content = opencv_yaml(cal.camera, cal.rms_px)
    else:
        content = ros_camera_info(cal.camera, Path(args.output).stem)
    write_files({args.output: content})
    c = cal.camera
    print(f"calibrated {c.model} from {len(views)} views ({sum(len(i) for i in cal.ids)} "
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
    print(f"  projection 1-sigma at the centre {unc[0]:.4f} px, worst corner "
          f"{np.nanmax(unc[1:]):.4f} px")
    if cal.dropped:
        print("  outliers dropped: " + ", ".join(f"{i}:{c_}({e:.2f} px)"
                                                 for i, c_, e in cal.dropped))
    if skipped:
        print("  skipped (no target): " + ", ".join(skipped))
    if diff is not None:
        print(f"  leave-{args.holdout}-out ({', '.join(left_out)}): model difference RMS "
              f"{extra['holdout']['rms_px']:.4f} px, max {extra['holdout']['max_px']:.4f} px")
    print(f"wrote {args.output} ({fmt})")
    return 0


def cmd_stereo(args) -> int:
    from .calibrate.mono import CalibrationOptions, calibrate
    from .calibrate.stereo import calibrate_rig
    from .camera import MODELS
    from .exports import format_for, rig_document, rig_opencv_yaml
    from .io import json_dumps, read_camera, write_files
    from .targets import load_target

    if len(args.left) != len(args.right):
        raise InputError(f"{len(args.left)} left images but {len(args.right)} right images; "
                         "give them in pairs, in the same order")
    fmt = format_for(args.output, args.format)  # --format offers json and opencv only
    target = load_target(args.target)
    given = {"left": read_camera(args.left_camera) if args.left_camera else None,
             "right": read_camera(args.right_camera) if args.right_camera else None}
    progress = Progress(args.quiet)
    t0 = time.perf_counter()
    notes = []
    try:
        (found_l, size_l), (found_r, size_r) = _detect_all([args.left, args.right], target,
                                                           progress, 0.5, args.jobs)
        pairs, skipped = [], []
        for pl, pr, vl, vr in zip(args.left, args.right, found_l, found_r):
            if vl is None or vr is None:
                skipped.append(f"{Path(pl).name}|{Path(pr).name}")
                continue
            pairs.append((vl, vr))
        if skipped:
            notes.append("skipped (one camera misses the target): " + ", ".join(skipped))
        if not pairs:
            raise InputError("no pair of images shows the target in both cameras")
        cams = {}
        opts = CalibrationOptions(model=args.model, fix=_names(args.fix))
        for side, found, size in (("left", found_l, size_l), ("right", found_r, size_r)):
            if given[side] is not None:
                if given[side].size != size:
                    raise InputError(f"the {side} camera file is {given[side].width}x"
                                     f"{given[side].height} but its images are "
                                     f"{size[0]}x{size[1]}")
                cams[side] = given[side]
            else:
                progress(f"calibrating the {side} camera", 0.6)
                views = [v for v in found if v is not None]
                cams[side] = calibrate(views, size[0], size[1], opts).camera
                notes.append(f"{side} camera calibrated from its {len(views)} images")
        def free(cam):  # each camera's own model decides which terms may move
            if args.hold_intrinsics:
                return ()
            return tuple(n for n in ("fx", "fy", "cx", "cy", *MODELS[cam.model])
                         if n not in _names(args.fix))

        progress("rig adjustment", 0.8)
        res = calibrate_rig(cams["left"], cams["right"], pairs, args.method,
                            free(cams["left"]), free(cams["right"]), args.centers)
    finally:
        progress.close()
    seconds = time.perf_counter() - t0
    if fmt == "json":
        content = json_dumps(rig_document(res, {"target": target.name, "notes": notes}))
    else:
        content = rig_opencv_yaml(res.rig, res.rms_px)
    write_files({args.output: content})
    rig = res.rig
    from .rotations import rotation_angle_deg, rotation_vector

    print(f"rig calibrated ({res.method}) from {len(res.views)} view pairs in {seconds:.1f} s; "
          f"RMS {res.rms_px:.4f} px; {res.rounds} bias-free rounds")
    rv = np.degrees(rotation_vector(rig.R))
    print(f"  R: rotation {rotation_angle_deg(rig.R):.4f} deg about "
          f"({rv[0]:.4f}, {rv[1]:.4f}, {rv[2]:.4f}) deg-vector, std {res.rotation_std_deg:.5f} "
          "deg")
    print(f"  T: ({rig.T[0]:.4f}, {rig.T[1]:.4f}, {rig.T[2]:.4f}) mm, std "
          f"({res.translation_std_mm[0]:.4f}, {res.translation_std_mm[1]:.4f}, "
          f"{res.translation_std_mm[2]:.4f}) mm; baseline {np.linalg.norm(rig.T):.4f} mm")
    for name, value in res.compared.items():
        if name.endswith("_error"):
            print(f"  {name[:-6]}: {value}")
        elif name != res.method:
            dR = rotation_angle_deg(np.asarray(value[0]) @ rig.R.T)
            dT = np.linalg.norm(np.asarray(value[1]) - rig.T)
            print(f"  {name}: differs by {dR:.5f} deg and {dT:.4f} mm")
    for n in notes:
        print("  " + n)
    print(f"wrote {args.output} ({fmt})")
    return 0


def _pixel_pairs(args):
    """(left, right) pixel arrays from --left/--right or a CSV of xl,yl,xr,yr rows."""
    import csv

    if args.csv:
        from .io import MAX_JSON_BYTES, _check_size

        path = Path(args.csv)
        _check_size(path, MAX_JSON_BYTES, "CSV file")
        rows = []
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                for k, row in enumerate(csv.reader(fh)):
                    if not row or row[0].strip().startswith("#"):
                        continue
                    try:
                        vals = [float(v) for v in row]
                    except ValueError:
                        if k == 0:
                            continue  # a header
                        raise InputError(f"{path}: line {k + 1} is not numbers") from None
                    if len(vals) != 4 or not np.all(np.isfinite(vals)):
                        raise InputError(f"{path}: line {k + 1} needs 4 finite numbers "
                                         "xl,yl,xr,yr")
                    rows.append(vals)
        except UnicodeDecodeError:
            raise InputError(f"{path} is not UTF-8 text") from None
        if not rows:
            raise InputError(f"{path} holds no point pairs")
        a = np.array(rows)
        return a[:, :2], a[:, 2:]
    if not args.left or not args.right:
        raise InputError("give --left X,Y and --right X,Y, or --csv FILE")
    return np.array([_floats(args.left, 2, "--left")]), np.array([_floats(args.right, 2,
                                                                          "--right")])


def cmd_locate(args) -> int:
    from .exports import rig_from_document
    from .io import json_dumps, read_json
    from .triangulate import locate

    if not (np.isfinite(args.sigma_px) and args.sigma_px >= 0):
        raise InputError("--sigma-px must be a non-negative number")
    rig = rig_from_document(read_json(args.rig, "rig file"))
    left, right = _pixel_pairs(args)
    res = locate(rig, left, right, args.sigma_px)
    pts = []
    for k in range(len(left)):
        sd = np.sqrt(np.diag(res.covariance[k]))
        pts.append({"left_px": left[k].tolist(), "right_px": right[k].tolist(),
                    "point_mm": res.points[k].tolist(),
                    "reprojection_px": [float(res.reprojection_left[k]),
                                        float(res.reprojection_right[k])],
                    "std_mm": sd.tolist(), "covariance_mm2": res.covariance[k].tolist()})
    if args.json:
        sys.stdout.write(json_dumps({"schema": "circlecal.points/1", "frame": "left camera, mm",
                                     "sigma_px": args.sigma_px, "method": res.method,
                                     "points": pts}))
        return 0
    print(f"{'X mm':>11} {'Y mm':>11} {'Z mm':>11}   {'sd X':>7} {'sd Y':>7} {'sd Z':>7}"
          f"   reproj L/R px   (left camera frame, sigma {args.sigma_px} px)")
    for p in pts:
        x, sd, rp = p["point_mm"], p["std_mm"], p["reprojection_px"]
        print(f"{x[0]:11.4f} {x[1]:11.4f} {x[2]:11.4f}   {sd[0]:7.4f} {sd[1]:7.4f} {sd[2]:7.4f}"
              f"   {rp[0]:.4f} / {rp[1]:.4f}")
    return 0


def cmd_rectify(args) -> int:
    import cv2

    from .exports import rig_from_document
    from .io import encode_image, read_image, read_json, write_files
    from .triangulate import rectify

    rig = rig_from_document(read_json(args.rig, "rig file"))
    out = Path(args.out)
    if not out.is_dir():
        raise InputError(f"output folder {out} does not exist")
    size = rig.left.size
    rect = rectify(rig)
    import io as _io

    buf = _io.BytesIO()
    np.savez_compressed(buf, left_map_x=rect.left_maps[0], left_map_y=rect.left_maps[1],
                        right_map_x=rect.right_maps[0], right_map_y=rect.right_maps[1],
                        R1=rect.R1, R2=rect.R2, P1=rect.P1, P2=rect.P2, Q=rect.Q)
    files = {out / "rectify_maps.npz": buf.getvalue()}
    for side, path, maps in (("left", args.left, rect.left_maps),
                             ("right", args.right, rect.right_maps)):
        if path:
            img = read_image(path, grey=False)
            if (img.shape[1], img.shape[0]) != size:
                raise InputError(f"{path} is not {size[0]}x{size[1]}")
            files[out / f"rectified_{side}.png"] = encode_image(
                cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR), ".png")
    write_files(files)
    print("wrote " + ", ".join(str(p) for p in files))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="circlecal",
                description="Bias-free camera calibration and binocular positioning from "
                            "planar circle targets. Units: mm and degrees; pixels (x, y) = "
                            "(column, row) with the top-left pixel centre at (0, 0).")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    t = sub.add_parser("target", help="write a printable target (SVG or PDF, 1:1 scale)",
                       description="Write a printable target at exact 1:1 millimetre scale, "
                                   "with its name and a 50 mm scale bar.")
    t.add_argument("target", help="built-in name (cumcm2008) or a YAML/JSON target file")
    t.add_argument("-o", "--output", required=True, help="output FILE.svg or FILE.pdf")
    t.set_defaults(func=cmd_target)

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
    r.add_argument("--blur", type=float, default=0.0, help="Gaussian PSF sigma, px")
    r.add_argument("--noise", type=float, default=0.0, help="read noise sigma, grey levels")
    r.add_argument("--electrons", type=float, default=0.0,
                   help="photo-electrons per grey level for shot noise (0: none)")
    r.add_argument("--gradient", default="0,0",
                   help="illumination gradient GX,GY: fractional change across width, height")
    r.add_argument("--vignetting", type=float, default=0.0,
                   help="fractional fall-off at the corners")
    r.add_argument("--gamma", type=float, default=1.0, help="output gamma")
    r.add_argument("--bits", type=int, choices=(8, 16), default=8, help="bit depth")
    r.add_argument("--paper", type=float, default=220.0, help="paper grey level (8-bit scale)")
    r.add_argument("--ink", type=float, default=30.0, help="ink grey level (8-bit scale)")
    r.add_argument("--supersample", type=int, default=16, help="samples per pixel side")
    r.add_argument("--seed", type=int, default=0, help="noise seed")
    r.add_argument("--motion-blur", default="0,0",
                   help="linear motion during the exposure: LENGTH_PX,ANGLE_DEG")
    r.add_argument("--jpeg", type=int, default=None,
                   help="compress the 8-bit image at this JPEG quality (1-100) first")
    r.add_argument("--board-margin", type=float, default=None,
                   help="the board ends this many mm beyond the circles (else: endless paper)")
    r.add_argument("--frame", type=float, default=0.0,
                   help="a printed ink frame this many mm wide inside the board's edge")
    r.add_argument("--rim", type=float, default=0.0,
                   help="a bright band this many mm wide just outside the board")
    r.add_argument("--surround", type=float, default=15.0,
                   help="grey level beyond the board (8-bit scale; default 15, a dark room)")
    r.set_defaults(func=cmd_render)

    dt = sub.add_parser("detect", help="find the target's circles and their centre images",
                        description="Detect the target's circles with sub-pixel edges, "
                                    "identify them, and estimate the image of each circle's "
                                    "centre (not the ellipse centre, unless --method "
                                    "conic-center). --json prints circlecal.detection/1.")
    dt.add_argument("image", help="input image (any format OpenCV reads)")
    dt.add_argument("--target", required=True, help="built-in name or target file")
    dt.add_argument("--camera", help="CAMERA.json; edge points are undistorted first, and "
                                     "centres are also given in the origin problem's frame")
    dt.add_argument("--method", default="exact",
                    choices=("exact", "conic-center", "tangent", "homography", "pole-polar"),
                    help="centre estimator (default exact: the most accurate available)")
    dt.add_argument("--json", action="store_true", help="print one JSON document")
    dt.set_defaults(func=cmd_detect)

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
    c.add_argument("--model", default="brown5", choices=("pinhole", "radial2", "brown5",
                                                         "rational8"), help="lens model")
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
    c.add_argument("--holdout", type=int, default=0,
                   help="also refit without K random views and report the model difference")
    c.add_argument("--global", dest="global_search", action="store_true",
                   help="initialise by differential evolution instead of the closed form")
    c.add_argument("--skip-missing", action="store_true",
                   help="skip images without the target instead of failing")
    c.add_argument("--jobs", type=int, default=None,
                   help="worker processes for detection (default: all cores)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=cmd_calibrate)

    st = sub.add_parser("stereo", help="calibrate a two-camera rig",
                        description="Calibrate the relative pose of two cameras (X_right = R "
                                    "X_left + T) from image pairs of the target: joint bundle "
                                    "adjustment (default), with composition of per-camera poses "
                                    "and the essential matrix reported beside it.")
    st.add_argument("--left", nargs="+", required=True, help="left images")
    st.add_argument("--right", nargs="+", required=True, help="right images, same order")
    st.add_argument("--target", required=True, help="built-in name or target file")
    st.add_argument("-o", "--output", required=True, help="RIG.json, or .yaml (OpenCV)")
    st.add_argument("--format", choices=("json", "opencv"), help="output format")
    st.add_argument("--left-camera", help="left CAMERA.json (else calibrated from its images)")
    st.add_argument("--right-camera", help="right CAMERA.json (else calibrated)")
    st.add_argument("--model", default="brown5", choices=("pinhole", "radial2", "brown5",
                                                          "rational8"),
                    help="lens model when the cameras are calibrated here")
    st.add_argument("--fix", help="parameters to hold in mono calibration, e.g. k3")
    st.add_argument("--method", default="joint", choices=("joint", "composition", "essential"))
    st.add_argument("--hold-intrinsics", action="store_true",
                    help="hold both cameras' intrinsics at their mono values (default: refine "
                         "them in the joint adjustment, which also makes the rig's standard "
                         "deviations include their uncertainty)")
    st.add_argument("--centers", default="exact", choices=("exact", "conic-center"))
    st.add_argument("--jobs", type=int, default=None,
                   help="worker processes for detection (default: all cores)")
    st.add_argument("--quiet", action="store_true", help="no progress bar")
    st.set_defaults(func=cmd_stereo)

    lo = sub.add_parser("locate", help="3-D points from a pixel in each camera",
                        description="Triangulate raw (distorted) pixel pairs with a calibrated "
                                    "rig (optimal: Lindstrom's niter2 correction; linear DLT "
                                    "as fallback). Points are in the left camera's frame, mm.")
    lo.add_argument("rig", help="RIG.json (circlecal.rig/1)")
    lo.add_argument("--left", help="left pixel X,Y")
    lo.add_argument("--right", help="right pixel X,Y")
    lo.add_argument("--csv", help="CSV file of xl,yl,xr,yr rows instead")
    lo.add_argument("--sigma-px", type=float, default=0.05,
                    help="pixel noise for the point covariance (default 0.05)")
    lo.add_argument("--json", action="store_true", help="print one JSON document")
    lo.set_defaults(func=cmd_locate)

    rc = sub.add_parser("rectify", help="rectification maps of a rig",
                        description="Write stereo rectification maps (NPZ) and, when images "
                                    "are given, the rectified images.")
    rc.add_argument("rig", help="RIG.json")
    rc.add_argument("-o", "--out", required=True, help="output folder")
    rc.add_argument("--left", help="a left image to rectify")
    rc.add_argument("--right", help="a right image to rectify")
    rc.set_defaults(func=cmd_rectify)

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
    sd.add_argument("--jobs", type=int, default=None,
                    help="worker processes, one study each (default: all cores)")
    sd.add_argument("--quiet", action="store_true", help="no progress bar")
    sd.set_defaults(func=cmd_study)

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

    d = sub.add_parser("demo", help="solve the origin problem (CUMCM 2008 A) end to end",
                       description="Solve the origin problem's four tasks on a rendered scene "
                                   "(and the problem's own image when ../shared/data is "
                                   "present) and write an HTML report, DIR/index.html.")
    d.add_argument("--out", default="demo_out", help="output folder (default demo_out)")
    d.add_argument("--full", action="store_true", help="full study grids (slower)")
    d.add_argument("--seed", type=int, default=0, help="seed of the studies")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    debug = "--debug" in (argv if argv is not None else sys.argv[1:])
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_USAGE
        return args.func(args)
    except _UsageError as exc:
        print(f"circlecal: error: {exc} (see circlecal --help)", file=sys.stderr)
        return EXIT_USAGE
    except CirclecalError as exc:
        print(f"circlecal: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("circlecal: error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (e.g. `| head`): not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")  # keep the exit flush quiet
        except OSError:
            pass
        return 141
    except MemoryError:
        print("circlecal: error: out of memory (is the input too large?)", file=sys.stderr)
        return EXIT_INPUT
    except Exception as exc:  # a bug: still one line, unless --debug
        if debug:
            raise
        print(f"circlecal: error: internal error: {type(exc).__name__}: {_one_line(exc)} "
              "(rerun with --debug for details)", file=sys.stderr)
        return EXIT_INTERNAL


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())

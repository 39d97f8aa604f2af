"""Reports: a calibration (CAMERA.json), a rig (RIG.json), and the origin problem's demo.

Each takes the documents or results and returns the HTML text; nothing here writes files.
"""

from __future__ import annotations

import numpy as np

from ..camera import INTRINSIC_NAMES, CameraModel, undistort_pixels
from . import plots
from .html import Page


def _param_rows(camera: CameraModel, std: dict) -> list[list]:
    rows = []
    for name, value in zip(INTRINSIC_NAMES, camera.intrinsics):
        sd = std.get(name)
        if sd is None and value == 0:
            continue
        rows.append([name, float(value), float(sd) if sd is not None else "fixed"])
    return rows


def camera_section(page: Page, doc: dict) -> None:
    """Residuals, heat map, distortion, coverage, parameters and uncertainty of a calibration
    document (``circlecal.camera/1`` with views)."""
    cam = CameraModel.from_dict(doc)
    W, H = cam.size
    views = doc.get("views", [])
    pts = [np.asarray(v["points_px"], float).reshape(-1, 2) for v in views if v.get("points_px")]
    res = [np.asarray(v["residuals_px"], float).reshape(-1, 2) for v in views
           if v.get("points_px")]
    page.p(f"{cam.model} model, {W}x{H}, {len(views)} views, RMS {doc.get('rms_px', 0):.4f} "
           f"px; initialisation: {doc.get('initialisation', '?')}; "
           f"{doc.get('bias_free_rounds', 0)} bias-free rounds.")
    page.table(["parameter", "value", "standard deviation"],
               _param_rows(cam, doc.get("std", {})))
    page.table(["view", "RMS px", "circles"],
               [[v["image"], float(v["rms_px"]), len(v.get("ids", []))] for v in views])
    if doc.get("dropped"):
        page.p("outliers dropped: " + ", ".join(f"{d['image']}:{d['id']} "
                                                f"({d['residual_px']:.3f} px)"
                                                for d in doc["dropped"]))
    if pts:
        page.image(plots.residual_vectors(W, H, pts, res), "Residual vectors of every view "
                   "(predicted minus observed), magnified; one colour per view.")
        page.image(plots.residual_heatmap(W, H, np.vstack(pts), np.vstack(res)),
                   "Mean residual length per image cell.")
        page.image(plots.coverage(W, H, pts), "Coverage of the image by the observations.")
    page.image(plots.distortion_field(cam), "The lens distortion: how far each ideal pixel "
               "moves.")
    unc = doc.get("projection_std_px")
    if unc and unc.get("shape"):
        page.image(plots.uncertainty_map(W, H, np.asarray(unc["pixels"]),
                                         np.asarray(unc["std_px"]), tuple(unc["shape"])),
                   "Projection uncertainty (1 sigma) from the covariance of all parameters, "
                   "propagated through the poses as mrcal does.")
    jack = doc.get("projection_std_jackknife_px")
    if jack:
        page.image(plots.uncertainty_map(W, H, np.asarray(jack["pixels"]),
                                         np.asarray(jack["std_px"]), tuple(jack["shape"])),
                   f"Projection uncertainty (1 sigma) by the jackknife over {jack['groups']} "
                   "groups of views: how far the lens map moves when a group is left out.")
    u = doc.get("uncertainty", {})
    rows = [[k, float(u[k]["center_px"]), float(u[k]["worst_corner_px"])]
            for k in ("covariance", "jackknife") if k in u]
    if rows:
        page.table(["projection 1 sigma from", "image centre px", "worst corner px"], rows)
        page.p(f"Trusted: {u.get('trusted', 'covariance')}. The covariance assumes independent "
               "pixel noise; the jackknife holds when residuals are correlated within views "
               "(a board's own errors, unmodelled lens effects), as they are on real photos.")
    if doc.get("holdout"):
        h = doc["holdout"]
        exp = ", ".join(f"{v:.4f} px from the {k}" for k, v in
                        h.get("expected_rms_px", {}).items())
        page.p(f"leave-out cross-check without {', '.join(h['left_out'])}: model difference "
               f"RMS {h['rms_px']:.4f} px, max {h['max_px']:.4f} px (rotation fitted)"
               + (f"; expected RMS {exp}" if exp else "") + ".")
    sel = doc.get("model_selection")
    if sel is not None:  # checked as the file's reader checks it, then drawn from that
        from ..exports import _selection_from

        sel = _selection_from(sel).to_document()
    if sel:
        auto = sel.get("requested", "auto") == "auto"
        page.h3("The lens model and the board, chosen by held-out evidence" if auto else
                f"The board, chosen by held-out evidence (lens model {sel['chosen']}, "
                "named)")
        if auto:
            page.p(f"{sel['folds']}-fold over views: {sel['reason']}.")
        if sel.get("board"):
            page.p(f"Board model by the same folds: {sel.get('board_reason', '')}.")

        def chosen(e):
            return e["model"] == sel["chosen"] and e.get("board", "") == sel.get("board", "")

        page.table(["model", "board", "fit RMS px", "held-out RMS px", "standard error px",
                    "fold spread px"],
                   [[("* " if chosen(e) else "") + e["model"], e.get("board") or "-",
                     *[(("not judged on folds" if not e.get("judged", True) and
                         k != "fit_rms_px" else "not determined") if e.get(k) is None
                        else e[k]) for k in
                       ("fit_rms_px", "heldout_rms_px", "heldout_se_px", "fold_spread_px")]]
                    for e in sel["candidates"]])
    board = doc.get("board")
    if board:
        page.h3("The board's shape, estimated with the lens")
        page.p(f"model {board['model']}: peak-to-valley {board['peak_to_valley_mm']:.4f} +- "
               f"{board['peak_to_valley_std_mm']:.4f} mm over the circles"
               + (f"; {board['formula']}" if board.get("formula") else "") + ".")
        if board["model"] == "warp":  # free heights are drawn below, circle by circle
            page.table(["parameter", "value mm", "standard deviation mm"],
                       [[n, float(v), float(board["parameter_std"][n])]
                        for n, v in board["parameters"].items()])
        page.image(plots.board_shape(board), "Each circle's estimated height off the "
                   "nominal board plane (mm; labels in micrometres).")
    elif (sel or {}).get("board") == "flat":
        page.p("The board was taken as flat: " + str(sel.get("board_reason", "")) + ".")
    else:
        page.p("The board was taken as flat (--board flat, or fewer than 6 views).")
    for w in doc.get("warnings", []):
        page.p(f"warning: {w}", cls="note")


def camera_report(doc: dict) -> str:
    page = Page("circlecal calibration report")
    camera_section(page, doc)
    return page.render()


def epipolar_distance(rig, left_px: np.ndarray, right_px: np.ndarray) -> np.ndarray:
    """The right centres' distances (ideal px) to the epipolar lines of their left centres,
    for a two-camera :class:`~circlecal.triangulate.Rig`."""
    ul, _ = undistort_pixels(rig.left, np.asarray(left_px, float))
    ur, _ = undistort_pixels(rig.right, np.asarray(right_px, float))
    lines = np.c_[ul, np.ones(len(ul))] @ rig.F.T
    return np.abs(np.sum(lines * np.c_[ur, np.ones(len(ur))], axis=1)) / \
        np.hypot(lines[:, 0], lines[:, 1])


def epipolar_distances(doc: dict) -> list[np.ndarray]:
    """Per view, the right centres' distances (ideal px) to the epipolar lines of the left."""
    from ..exports import rig_from_document

    rig = rig_from_document(doc)
    return [epipolar_distance(rig, pl, pr)
            for pl, pr in zip(doc.get("points_px", {}).get("left", []),
                              doc.get("points_px", {}).get("right", []))]


def rig_report(doc: dict, left_img: np.ndarray | None = None,
               right_img: np.ndarray | None = None) -> str:
    """A rig document's report: R, T with standard deviations, the methods compared, residuals,
    the epipolar error and (with images) the rectified pair."""
    from ..exports import rig_from_document
    from ..rotations import rotation_angle_deg
    from ..triangulate import rectify

    rig = rig_from_document(doc)
    page = Page("circlecal rig report")
    page.h2("Relative pose (X_right = R X_left + T)")
    page.p(f"method {doc.get('method')}, {len(doc.get('views', []))} view pairs, RMS "
           f"{doc.get('rms_px', 0):.4f} px; rotation {rotation_angle_deg(rig.R):.4f} deg "
           f"(std {doc.get('rotation_std_deg', 0):.5f} deg), baseline "
           f"{np.linalg.norm(rig.T):.4f} mm.")
    sd = doc.get("translation_std_mm", [np.nan] * 3)
    page.table(["", "x", "y", "z"], [["T [mm]", *map(float, rig.T)],
                                      ["std T [mm]", *map(float, sd)]])
    rows = []
    for name, m in doc.get("methods", {}).items():
        if "error" in m:
            rows.append([name, m["error"], "", ""])
        else:
            R, T = np.asarray(m["R"]), np.asarray(m["T"])
            rows.append([name, float(rotation_angle_deg(R @ rig.R.T)),
                         float(np.linalg.norm(T - rig.T)), ", ".join(f"{v:.3f}" for v in T)])
    page.table(["method", "rotation difference [deg]", "translation difference [mm]",
                "T [mm]"], rows)
    for side in ("left", "right"):
        page.h2(f"{side} camera")
        cam = CameraModel.from_dict(doc[side])
        page.table(["parameter", "value", "standard deviation"],
                   _param_rows(cam, doc.get(f"{side}_std", {})))
        page.image(plots.distortion_field(cam), f"Distortion of the {side} camera.")
        pts = [np.asarray(p, float).reshape(-1, 2) for p in doc.get("points_px", {}).get(side,
                                                                                          [])]
        res = [np.asarray(r, float).reshape(-1, 2) for r in doc.get("residuals_px", {}).get(side,
                                                                                            [])]
        if pts and len(pts) == len(res):
            page.image(plots.residual_vectors(cam.width, cam.height, pts, res),
                       f"Residual vectors, {side} camera.")
    ep = epipolar_distances(doc)
    if ep:
        page.h2("Epipolar error")
        page.image(plots.epipolar_errors(ep), "Distance of each right centre to the epipolar "
                   "line of its left centre (ideal pixels).")
    if left_img is not None and right_img is not None:
        rect = rectify(rig).remap(left_img, right_img)
        page.h2("Rectified pair")
        page.image(plots.image_pair(rect[0], rect[1], "rectified: corresponding points lie "
                                                      "on the same row"),
                   "The rectified images with horizontal lines.")
    return page.render()


def pairwise_epipolar(doc: dict) -> dict[tuple[str, str], np.ndarray]:
    """For every pair of cameras of a rig/2 document, the distances (ideal px) of camera j's
    centres to the epipolar lines of camera i's, over the circles both saw at a moment."""
    from ..exports import multirig_from_document

    rig = multirig_from_document(doc)
    by_moment: dict = {}
    for o in doc.get("observations", []):
        by_moment.setdefault(o["moment"], {})[o["camera"]] = o
    out: dict = {}
    for i, a in enumerate(rig.names):
        for b in rig.names[i + 1:]:
            pair = rig.pair(a, b)
            d = []
            for seen in by_moment.values():
                if a not in seen or b not in seen:
                    continue
                ids = [k for k in seen[a]["ids"] if k in set(seen[b]["ids"])]
                pa = np.array([seen[a]["points_px"][seen[a]["ids"].index(k)] for k in ids])
                pb = np.array([seen[b]["points_px"][seen[b]["ids"].index(k)] for k in ids])
                if len(ids):
                    d.append(epipolar_distance(pair, pa, pb))
            if d:
                out[a, b] = np.concatenate(d)
    return out


def multirig_report(doc: dict) -> str:
    """A rig/2 document's report: every camera's parameters, position and its sigma, a top
    view of the cameras and board placements, each camera's residuals, and the pairwise
    epipolar errors."""
    from ..exports import multirig_from_document
    from ..rotations import rotation_matrix

    rig = multirig_from_document(doc)
    page = Page(f"circlecal rig report: {len(rig.names)} cameras")
    page.h2("Cameras (X_cam = R X_ref + T, the first camera the reference)")
    page.p(f"{len(doc.get('moments', []))} moments, RMS {doc.get('rms_px', 0):.4f} px, "
           f"{doc.get('bias_free_rounds', 0)} bias-free rounds; target {doc.get('target')}.")
    rows = []
    for cam, e in zip(doc["cameras"], doc["extrinsics"]):
        rows.append([cam["name"], cam.get("model"), f"{cam['width']}x{cam['height']}",
                     cam.get("views"), cam.get("rms_px"),
                     ", ".join(f"{v:.3f}" for v in e.get("position_mm", [])),
                     ", ".join(f"{v:.4f}" for v in e.get("position_std_mm", [])),
                     e.get("rotation_std_deg")])
    page.table(["camera", "model", "size", "views", "RMS [px]", "position [mm]",
                "sigma position [mm]", "sigma rotation [deg]"], rows)
    C = -np.einsum("nji,nj->ni", rig.R, rig.T)
    axes = rig.R[:, 2, :]  # each camera's optical axis in the reference frame
    poses = doc.get("board_poses", {})
    rv, tv = np.asarray(poses.get("rvecs", []), float), np.asarray(poses.get("tvecs", []),
                                                                   float)
    if len(rv):
        Rm = np.array([rotation_matrix(r) for r in rv])
        normals = Rm[:, :, 2]
        links = [(rig.names.index(lk["cameras"][0]), rig.names.index(lk["cameras"][1]),
                  int(lk["shared"])) for lk in doc.get("graph", {}).get("links", [])]
        page.image(plots.rig_top_view(C, axes, rig.names, tv, normals, links),
                   "The rig from above.")
    for cam_doc, cam in zip(doc["cameras"], rig.cameras):
        name = cam_doc["name"]
        page.h3(f"camera {name}")
        page.table(["parameter", "value", "standard deviation"],
                   _param_rows(cam, cam_doc.get("std", {})))
        obs = [o for o in doc.get("observations", []) if o["camera"] == name]
        pts = [np.asarray(o["points_px"], float).reshape(-1, 2) for o in obs]
        res = [np.asarray(o["residuals_px"], float).reshape(-1, 2) for o in obs]
        if pts:
            page.image(plots.residual_vectors(cam.width, cam.height, pts, res),
                       f"Residual vectors, camera {name}.")
    ep = pairwise_epipolar(doc)
    if ep:
        page.h2("Pairwise epipolar error")
        page.table(["cameras", "centres", "RMS [px]", "max [px]"],
                   [[f"{a} - {b}", len(d), float(np.sqrt(np.mean(d**2))), float(d.max())]
                    for (a, b), d in ep.items()])
    return page.render()


#: A report is HTML, and its file says so.
REPORT_EXTENSIONS = (".html", ".htm")


def write_report(input_path, output=None, left=None, right=None) -> str:
    """Write the HTML report of a CAMERA.json or RIG.json (default: beside it, .html); a rig
    report may show a rectified pair of ``left`` and ``right`` images. Returns the path."""
    from pathlib import Path

    from ..errors import InputError
    from ..io import check_suffix, read_image, read_json, write_files

    output = str(output or Path(input_path).with_suffix(".html"))
    check_suffix(output, REPORT_EXTENSIONS, "the report (HTML)")
    doc = read_json(input_path, "calibration file")
    schema = doc.get("schema") if isinstance(doc, dict) else None
    if schema == "circlecal.camera/1":
        if left or right:
            raise InputError("--left/--right images belong to a rig report")
        text = _drawn(camera_report, input_path, doc)
    elif schema == "circlecal.rig/1":
        if bool(left) != bool(right):
            raise InputError("give both --left and --right images, or neither")
        imgs = (read_image(left), read_image(right)) if left else (None, None)
        text = _drawn(rig_report, input_path, doc, *imgs)
    elif schema == "circlecal.rig/2":
        if left or right:
            raise InputError("--left/--right images belong to a two-camera rig report")
        text = multirig_report(doc)  # its reader checks the document whole first
    else:
        raise InputError(f"{input_path} is neither circlecal.camera/1 nor a circlecal.rig "
                         "file")
    write_files({output: text})
    return output


def _drawn(report, path, doc: dict, *args) -> str:
    """The report of a camera/1 or rig/1 document, whose optional sections (views, methods,
    residuals, holdout, ...) are read as they are drawn: a section of the wrong type or shape
    is one error naming the file, not a crash. (A rig/2 document's reader checks it whole
    before drawing.)"""
    from ..errors import InputError

    try:
        return report(doc, *args)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        if isinstance(exc, InputError):
            raise
        detail = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
        raise InputError(f"{path} has a malformed section the report reads: "
                         f"{detail[:120]}") from None

"""Cross-validation of a calibration by two disjoint halves of its views (issue 31).

A projection sigma is a prediction: two calibrations of one lens from independent views
should differ by about ``sqrt(s_a^2 + s_b^2)`` where each predicts ``s``. The check is the
one mrcal users make by hand: split the views into two halves balanced in pose, calibrate
each with the same model and board, and compare the two lens maps over the image with the
rotation between their frames fitted (:func:`~circlecal.calibration.mono.model_difference`;
a principal-point shift is almost a rotation, and only what no rotation explains is a
difference of the lens maps). The observed difference is the user's own evidence on their
own data; the predicted one is each sigma the halves report, for the same quantity: their
intrinsics' covariances propagated to the rotation-fitted difference of the maps
(:func:`lens_map_std`), and their jackknife maps (already of that kind) where both ran one.

What it cannot see: an error common to both halves. A board's own print errors are the same
in every view, so they bias both halves alike and leave their difference; a sigma that
includes them (larger residuals) then predicts more than the halves show.

>>> import numpy as np
>>> normals = np.array([[0.3, 0], [0.31, 0], [-0.3, 0], [-0.29, 0]])
>>> a, b = split_by_pose(normals, np.zeros((4, 2)), np.full(4, 500.0))
>>> sorted(a + b), sorted(a) != sorted(b), len(a) == len(b)
([0, 1, 2, 3], True, True)
>>> sorted(np.sign(normals[a, 0]).tolist())  # one of each tilt in each half
[-1.0, 1.0]
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..rotations import rotation_matrix

#: Fewest views a half may have: a lens model with distortion from fewer is not determined
#: well enough for its difference to mean anything.
MIN_HALF_VIEWS = 4
#: The inner region of the image, as a share of its width and of its height about the centre
#: (mrcal's and the real sets' "inner 60 %").
INNER_SHARE = 0.6


def split_by_pose(normals: np.ndarray, directions: np.ndarray, distances: np.ndarray
                  ) -> tuple[list[int], list[int]]:
    """Two halves of the views, balanced in pose: the views are paired greedily by nearest
    pose (each in turn with its nearest unpaired one) and the two of each pair go to
    different halves, so each half sees every kind of pose the other does.

    Parameters
    ----------
    normals : (V, 2) the x and y components of each view's board normal in the camera frame
        (its tilt)
    directions : (V, 2) the x and y components of the unit direction to each board's origin
        (where it lies in the image)
    distances : (V,) the distance to each board's origin, mm

    Returns
    -------
    The view indices of the two halves (sizes differ by at most one).
    """
    features = np.column_stack([normals, directions, np.log(distances)])
    scale = features.std(axis=0)
    features = features / np.where(scale > 1e-12, scale, 1.0)
    left = list(range(len(features)))
    halves: tuple[list[int], list[int]] = ([], [])
    turn = 0
    while len(left) >= 2:
        i = left.pop(0)
        d = np.linalg.norm(features[left] - features[i], axis=1)
        j = left.pop(int(np.argmin(d)))
        # alternate which half takes the pair's first view: neither half is the "first ones"
        halves[turn].append(i)
        halves[1 - turn].append(j)
        turn = 1 - turn
    if left:
        halves[int(len(halves[0]) > len(halves[1]))].append(left[0])
    return sorted(halves[0]), sorted(halves[1])


@dataclass(frozen=True)
class CrossValidation:
    """Two calibrations from disjoint halves of the views, compared (see the module).

    Attributes
    ----------
    halves : the view names of each half
    pixels : (N, 2) where the maps are compared: the 16x12 grid of
        :func:`~circlecal.calibration.mono.pixel_grid`, px
    inner : (N,) which of them lie in the inner :data:`INNER_SHARE` of the image
    difference_px : (N,) how far the two halves' lens maps differ there after fitting the
        rotation between their frames, px
    predicted_px : per sigma kind, (N,) the difference it predicts, px: "covariance"
        (:func:`lens_map_std`), and "jackknife" (``sqrt(s_a^2 + s_b^2)`` of the halves'
        jackknife maps) where both halves ran one
    notes : why a prediction is missing (a half's jackknife not run, and why)
    """

    halves: tuple[list[str], list[str]]
    pixels: np.ndarray
    inner: np.ndarray
    difference_px: np.ndarray
    predicted_px: dict[str, np.ndarray]
    notes: tuple[str, ...] = ()

    def observed_rms(self, region: str = "whole") -> float:
        """RMS of the observed difference over ``region`` ("inner" or "whole"), px."""
        return _rms(self.difference_px[self._where(region)])

    def predicted_rms(self, kind: str = "covariance", region: str = "whole") -> float:
        """RMS of the difference a sigma kind predicts over ``region``, px."""
        return _rms(self.predicted_px[kind][self._where(region)])

    def ratio(self, kind: str = "covariance", region: str = "whole") -> float:
        """Predicted over observed RMS: 1 where the sigma is honest, below 1 where it is too
        small."""
        return self.predicted_rms(kind, region) / self.observed_rms(region)

    def _where(self, region: str) -> np.ndarray:
        if region == "inner":
            return self.inner
        if region == "whole":
            return np.ones(len(self.pixels), bool)
        raise InputError(f"unknown region {region!r}; expected inner or whole")

    def table(self) -> str:
        """The comparison as text: per region, the observed RMS and each prediction with its
        ratio to it."""
        kinds = list(self.predicted_px)
        a, b = self.halves
        lines = [f"cross-validation: two halves of {len(a)} and {len(b)} views, balanced in "
                 "pose; their lens maps compared with the rotation fitted (one split: a "
                 "single draw, whose ratios vary between splits)",
                 f"  {'region':<13} {'observed RMS':>13}" +
                 "".join(f" {'predicted (' + k + ')':>26}" for k in kinds) +
                 "   (predicted / observed: below 1, the sigma is too small)"]
        for region, label in (("inner", f"inner {INNER_SHARE:.0%}"), ("whole", "whole image")):
            cells = "".join(f" {self.predicted_rms(k, region):13.4f} px "
                            f"({self.ratio(k, region):5.2f}x)" for k in kinds)
            lines.append(f"  {label:<13} {self.observed_rms(region):10.4f} px{cells}")
        lines += [f"  {n}" for n in self.notes]
        return "\n".join(lines)


    def to_document(self) -> dict:
        """The summary CAMERA.json keeps (``cross_validation``): the halves' views, and per
        region the observed RMS and each prediction's RMS (px; null where none is finite)."""
        def finite(v: float):
            return v if np.isfinite(v) else None

        regions = ("inner", "whole")
        return {"halves": [list(h) for h in self.halves], "inner_share": INNER_SHARE,
                "observed_rms_px": {r: finite(self.observed_rms(r)) for r in regions},
                "predicted_rms_px": {k: {r: finite(self.predicted_rms(k, r)) for r in regions}
                                     for k in self.predicted_px}}


def _rms(values: np.ndarray) -> float:
    v = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(v * v))) if v.size else float("nan")


def lens_map_std(a, b, pixels: np.ndarray) -> np.ndarray:
    """The 1-sigma radius (px) of the difference of two independent calibrations' lens maps
    at ``pixels`` ((N, 2)) after the rotation between their frames is fitted: what
    :func:`~circlecal.calibration.mono.model_difference` (``fit_rotation=True``) between
    them should show, from their intrinsics' covariances.

    Linearised at ``a``'s camera: a ray r seen at pixel q projects to q + G (theta_b -
    theta_a) under the other intrinsics, G the projection's Jacobian in the intrinsics; the
    fitted rotation takes out the part in the span of Q, the Jacobian in a rotation of the
    rays, so the difference is M G delta with M = I - Q (Q'Q)^-1 Q' over all the pixels at
    once, and its covariance M G (S_a + S_b) G' M'. Each half's S is its covariance block of
    the intrinsics, the poses (and the board) marginalised. (:meth:`Calibration.projection_std`
    is another quantity: a point at a distance, fixed in the views' target frames, whose
    poses absorb part of an intrinsics error.)
    """
    from ..camera import INTRINSIC_NAMES, project, unproject

    cam = a.camera
    px = np.asarray(pixels, float).reshape(-1, 2)
    rays, ok = unproject(cam, px)
    _, J = project(cam, rays[ok], np.zeros(3), np.zeros(3), jacobians=True)
    total = np.zeros((len(INTRINSIC_NAMES), len(INTRINSIC_NAMES)))
    for cal in (a, b):
        if cal.bundle.covariance is None:
            raise InputError("cross-validation needs the halves' covariances")
        names = list(cal.bundle.free)
        ni = len(names)
        # the free parameters to the 13 intrinsics (fy follows fx where the two are tied)
        T = np.zeros((len(INTRINSIC_NAMES), ni))
        for j, n in enumerate(names):
            T[INTRINSIC_NAMES.index(n), j] = 1.0
        if "fy" not in names and "fx" in names and "fy" in cal.std:
            T[1, names.index("fx")] = cal.camera.fy / cal.camera.fx
        total += T @ cal.bundle.covariance[:ni, :ni] @ T.T
    G = J["intrinsics"].reshape(-1, len(INTRINSIC_NAMES))
    Q = J["rvec"].reshape(-1, 3)
    M = np.eye(len(G)) - Q @ np.linalg.solve(Q.T @ Q, Q.T)
    MG = M @ G
    var = np.einsum("ij,jk,ik->i", MG, total, MG).reshape(-1, 2).sum(axis=1)
    out = np.full(len(px), np.nan)
    out[ok] = np.sqrt(np.clip(var, 0, None))
    return out


def check_view_count(views: int) -> None:
    """Refuse a cross-validation of fewer than ``2 * MIN_HALF_VIEWS`` views (InputError)."""
    if views < 2 * MIN_HALF_VIEWS:
        raise InputError(f"cross-validation needs at least {2 * MIN_HALF_VIEWS} views (two "
                         f"halves of {MIN_HALF_VIEWS}); there are {views}")


def check_board(board: str, views: int) -> None:
    """Refuse a cross-validation whose halves (of about ``views / 2``) cannot fit the board
    model named for all the views: each half is fitted with the same board, and one height
    per circle needs :data:`~circlecal.calibration.selection.MIN_FREE_VIEWS`, a warp
    :data:`~circlecal.calibration.board.MIN_WARP_VIEWS`."""
    from .board import MIN_WARP_VIEWS
    from .selection import MIN_FREE_VIEWS

    need = {"free": MIN_FREE_VIEWS, "warp": MIN_WARP_VIEWS}.get(board)
    if need is not None and views // 2 < need:
        raise InputError(f"cross-validation: halves of {views // 2} views cannot fit the "
                         f"board model {board} (it needs {need} views); give {2 * need} "
                         "views or more, or another --board")


def cross_validate(full, views: list, calibrate_views: Callable[[list], object]
                   ) -> CrossValidation:
    """Calibrate two disjoint halves of ``views`` and compare them (see the module).

    Parameters
    ----------
    full : the :class:`~circlecal.calibration.mono.Calibration` of all the views: its poses
        balance the halves, and its model and board are the halves' (its ``options``)
    views : the :class:`~circlecal.calibration.mono.CalibrationView` s it was fitted to
    calibrate_views : fits a list of views with ``full``'s options and returns its
        Calibration (with a jackknife where one can be run)

    Raises
    ------
    InputError with fewer than ``2 * MIN_HALF_VIEWS`` views, or where a half cannot be
    calibrated (naming the half).
    """
    from .mono import model_difference, pixel_grid

    check_view_count(len(views))
    check_board(full.options.board, len(views))
    # the views in a canonical order (by name, then as given): the greedy pairing, and so the
    # halves, do not depend on the order the images were given
    views = [views[k] for k in sorted(range(len(views)), key=lambda k: (views[k].name, k))]
    pose = {name: k for k, name in enumerate(full.views)}
    at = [pose[v.name] for v in views]
    R = np.array([rotation_matrix(full.rvecs[k]) for k in at])
    t = np.asarray(full.tvecs, float)[at]
    distance = np.linalg.norm(t, axis=1)
    first, second = split_by_pose(R[:, :2, 2], t[:, :2] / distance[:, None], distance)
    fits = []
    for number, half in ((1, first), (2, second)):
        try:
            fits.append(calibrate_views([views[k] for k in half]))
        except InputError as exc:
            raise InputError(f"cross-validation: half {number} ({len(half)} views) could not "
                             f"be calibrated: {exc}") from None
    a, b = fits
    W, H = full.camera.size
    grid = pixel_grid(W, H)
    inner = (np.abs(grid[:, 0] - (W - 1) / 2) <= INNER_SHARE * W / 2) & \
        (np.abs(grid[:, 1] - (H - 1) / 2) <= INNER_SHARE * H / 2)
    predicted = {"covariance": lens_map_std(a, b, grid)}
    notes = []
    if a.jackknife is not None and b.jackknife is not None:
        # (the jackknife is evaluated on the same grid)
        predicted["jackknife"] = np.hypot(a.jackknife.std_px, b.jackknife.std_px)
    else:
        notes = [f"no jackknife prediction: half {k} ran none"
                 + (f" ({h.jackknife_missing})" if getattr(h, "jackknife_missing", "") else "")
                 for k, h in ((1, a), (2, b)) if h.jackknife is None]
    return CrossValidation(([views[k].name for k in first], [views[k].name for k in second]),
                           grid, inner, model_difference(a.camera, b.camera, grid,
                                                         fit_rotation=True), predicted,
                           tuple(notes))

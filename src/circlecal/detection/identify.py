"""Identification: which detected ellipse images which circle of the target.

``cumcm2008`` is identified from geometry alone: B is the middle one of the only collinear
triple (A, B, C), nearer A; D and E follow from the print being seen from its front: the
square A-C-D-E must appear convex with positive turns (target x right and y up, image y
down). Every candidate 5-subset of ellipses (extra blobs are allowed) is scored by how well
one homography maps the target's centres onto the ellipse centres; the best consistent one
wins.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from ..errors import InputError, TargetNotFound, ViewRefused
from ..homography import apply_homography, fit_homography
from ..targets import GRID_LAYOUTS, Target
from .grid import identify_grid

#: Most candidate ellipses searched for the 5 circles of ``cumcm2008`` (largest first).
MAX_CANDIDATES = 14


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _convex_front(*quad) -> bool:
    """True when the quadrilateral, in this cyclic order, is convex with every turn positive.

    A homography of a plane in front of the camera keeps a convex quadrilateral convex and its
    vertex order; the square A-C-D-E, clockwise in the target's y-up frame, is seen from the
    front with positive turns in the image's y-down frame.
    """
    q = np.asarray(quad)
    for k in range(4):
        if _cross(q[(k + 1) % 4] - q[k], q[(k + 2) % 4] - q[(k + 1) % 4]) <= 0:
            return False
    return True


def identify_cumcm(centers: np.ndarray, radii_px: np.ndarray, target: Target) -> dict[str, int]:
    """Assign the ``cumcm2008`` ids to ellipses.

    Parameters
    ----------
    centers : (N, 2) ellipse centres, px
    radii_px : (N,) a size per ellipse (e.g. sqrt(a b)), px
    target : the ``cumcm2008`` target (ids A..E)

    Returns
    -------
    dict id -> index into ``centers``; empty when no consistent assignment exists.
    """
    n = min(len(centers), MAX_CANDIDATES)
    if n < 5:
        return {}
    model = {cid: target.centers[target.index_of(cid)] for cid in "ABCDE"}
    best, best_score = {}, np.inf
    for subset in combinations(range(n), 5):
        P = centers[list(subset)]
        size = float(np.median(radii_px[list(subset)]))
        for i, j, k in combinations(range(5), 3):
            for mid, ends in ((i, (j, k)), (j, (i, k)), (k, (i, j))):
                e1, e2 = P[ends[0]], P[ends[1]]
                seg = e2 - e1
                L = np.linalg.norm(seg)
                if L < 3 * size:
                    continue
                off = abs(_cross(seg, P[mid] - e1)) / L
                along = np.dot(P[mid] - e1, seg) / L**2
                if off > 0.25 * size or not 0.05 < along < 0.95:
                    continue
                a_idx, c_idx = (ends[0], ends[1]) if along < 0.5 else (ends[1], ends[0])
                rest = [q for q in range(5) if q not in (mid, a_idx, c_idx)]
                A, C = P[a_idx], P[c_idx]
                for e_idx, d_idx in (rest, rest[::-1]):
                    if not _convex_front(A, C, P[d_idx], P[e_idx]):
                        continue  # seen from the back, or not this assignment
                    order = {"A": a_idx, "B": mid, "C": c_idx, "D": d_idx, "E": e_idx}
                    src = np.array([model[c] for c in "ABCDE"])
                    dst = np.array([P[order[c]] for c in "ABCDE"])
                    try:
                        H = fit_homography(src, dst)
                    except InputError:
                        continue
                    res = np.linalg.norm(apply_homography(H, src) - dst, axis=1).max()
                    score = res / size
                    if score < best_score:
                        best_score = score
                        best = {c: subset[order[c]] for c in "ABCDE"}
    # ellipse centres are biased by up to ~2 px, far less than a circle's size
    return best if best_score < 0.3 else {}


def _is_cumcm(target: Target) -> bool:
    """The origin problem's geometry, by ids and positions (whatever the file calls it)."""
    from ..targets import load_target

    ref = load_target("cumcm2008")
    return (target.layout == "circles" and sorted(target.ids) == sorted(ref.ids)
            and all(np.allclose(target.centers[target.index_of(i)], ref.centers[k])
                    for k, i in enumerate(ref.ids)))


#: The identified circles' radius on the target plane (through the identification's
#: homography), divided by the target's, must lie within this band: five dots of a grid, or a
#: spec in the wrong units, are not the target. Loose on purpose: it tests the spec against
#: the image, not one circle against another.
SIZE_BAND = (0.6, 1.6)
#: The smallest relative tolerance (on the logarithm of a radius on the plane) within which an
#: ellipse is "of the size of" a target circle: a few percent, above the fit of a small
#: ellipse (0.05 px on a radius of a few px) and a mild unmodelled lens distortion.
RADIUS_TOL_FLOOR = 0.05
#: The tolerance is this many times the identified circles' own largest deviation from their
#: common scale: a candidate inside the outline (or one step beyond a lattice's border) sees
#: the same mapping errors as they do, at most a little extrapolated.
RADIUS_TOL_SCATTER = 3.0
#: ... and at most this (0.70x-1.42x): a disk of 0.6x or 1.5x the target's radius (ln 1.5 =
#: 0.41) is never of its size, however much the identified circles scatter (a fisheye's
#: periphery, on a homography's plane: up to 0.12 measured on a 7x6 grid).
RADIUS_TOL_CAP = 0.35


def _ellipse_conics(centers: np.ndarray, axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(N, 3, 3) conics of ellipses (centres px, semi-axes px, angles radians), vectorised
    :func:`~circlecal.conics.ellipse_to_conic`: ``(x - c)^T A (x - c) = 1`` with
    ``A = R diag(1/a^2, 1/b^2) R^T``."""
    c, s = np.cos(angles), np.sin(angles)
    Rm = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (N, 2, 2)
    A = Rm @ (Rm.transpose(0, 2, 1) / axes[:, :, None] ** 2)
    Ac = np.einsum("nij,nj->ni", A, centers)
    C = np.empty((len(centers), 3, 3))
    C[:, :2, :2] = A
    C[:, :2, 2] = C[:, 2, :2] = -Ac
    C[:, 2, 2] = np.einsum("ni,ni->n", centers, Ac) - 1.0
    return C


def _plane_circles(H: np.ndarray, centers: np.ndarray, axes: np.ndarray,
                   angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Target-plane centres and radii (target units) of image ellipses, through the
    homography ``H`` (target -> image).

    An image conic ``x^T C x = 0`` pulled back by ``x ~ H X`` is the plane conic
    ``X^T (H^T C H) X = 0``: exactly the printed circle when ``H`` is the plane's mapping (no
    first-order step across the ellipse, and its centre is the circle's centre, not the
    biased back-projected ellipse centre). Its radius is the area-equivalent ``sqrt(a b)``:
    an ``H`` a little off makes it slightly elliptic.

    Returns
    -------
    plane : (N, 2) centres on the plane; radius : (N,); NaN for an ellipse whose pull-back is
    no real ellipse (it crosses the plane's horizon: not a disk on the plane in view)
    """
    from ..conics import conics_to_ellipses

    C = _ellipse_conics(centers, axes, angles)
    params, _ = conics_to_ellipses(H.T[None] @ C @ H[None])
    return params[:, :2], np.sqrt(params[:, 2] * params[:, 3])


def _radius_tolerance(log_rel: np.ndarray) -> float:
    """The tolerance on ``ln(radius on the plane / (scale x target radius))`` below which an
    ellipse is of the size of a target circle.

    ``log_rel`` are the identified circles' own logarithms of plane radius over target radius;
    their median is the common scale (``H`` is fitted to centres, so it carries the radii
    only up to blur and threshold effects), their largest deviation from it how well the
    mapping and the fits measure a radius here. :data:`RADIUS_TOL_SCATTER` times that, between
    :data:`RADIUS_TOL_FLOOR` and :data:`RADIUS_TOL_CAP`.
    """
    spread = float(np.max(np.abs(log_rel - np.median(log_rel))))
    return float(np.clip(RADIUS_TOL_SCATTER * spread, RADIUS_TOL_FLOOR, RADIUS_TOL_CAP))


def _of_target_size(radius: np.ndarray, scale: float, target_radii: np.ndarray,
                    tol: float) -> np.ndarray:
    """Which plane radii are, within ``tol`` in the logarithm, ``scale`` times one of the
    target's radii (a target of several sizes: any of them). NaN radii are not."""
    sizes = np.unique(target_radii)
    with np.errstate(invalid="ignore"):
        dev = np.abs(np.log(radius[:, None] / (scale * sizes[None])))
        return np.any(dev <= tol, axis=1)


def _continuation(target: Target) -> np.ndarray:
    """Where a lattice target's pattern would continue beyond its border: the target moved by
    each step to a nearest neighbour of its first circle, less the positions it already has
    (target units). Nearest-neighbour queries by a k-d tree: a grid of many thousand circles
    costs no all-pairs matrix."""
    from scipy.spatial import cKDTree  # only here: scenes with circles beside a grid

    c = target.centers
    tree = cKDTree(c)
    d0 = np.linalg.norm(c - c[0], axis=1)
    nn = float(d0[d0 > 0].min())  # a lattice's first circle has nearest neighbours at nn
    steps = c[np.abs(d0 - nn) < 0.25 * nn] - c[0]
    moved = np.vstack([c + v for v in np.vstack([steps, -steps])])
    new = moved[tree.query(moved, distance_upper_bound=0.25 * nn)[0] > 0.25 * nn]
    # the same site reached by several steps counts once: keep the first of each
    repeat = np.zeros(len(new), bool)
    for i, j in cKDTree(new).query_pairs(0.25 * nn):
        repeat[max(i, j)] = True
    return new[~repeat].reshape(-1, 2)


def check_distinguishable(assignment: dict[str, int], centers: np.ndarray, axes: np.ndarray,
                          target: Target, angles: np.ndarray | None = None) -> None:
    """Test an identification against what else the image holds.

    The identification's homography predicts the whole target plane. It is refused when
    - the circles found are not the target's size on that plane (their radius, divided by
      the target's, is outside :data:`SIZE_BAND`): five dots of a grid are not ``cumcm2008``;
      for an explicit target, identified from a few centres, every circle found must be (and
      must pull back to an ellipse at all);
    - ellipses of the size of the target's circles lie where the target has none: inside the
      target's own outline (an explicit target), or at three or more of the positions where a
      lattice target's pattern would continue beyond its border (a 4x5 block of a 7x6 grid is
      not a 4x5 target).

    "Of the size" is measured on the plane, against the identified circles' own radii there
    (:func:`_plane_circles`), within the tolerance their own scatter allows
    (:func:`_radius_tolerance`, a few percent): disks of other sizes printed on the board
    (0.6x, 1.5x its radius) are clutter, never a reason to refuse.

    Parameters
    ----------
    assignment : id -> index into ``centers``
    centers, axes : (N, 2) ellipse centres and semi-axes (a, b), px
    target : the target
    angles : (N,) ellipse angles (radians, of the a axis from the image x axis); None for
        circles in the image (a == b, where the angle is moot)

    Raises
    ------
    ViewRefused (a :class:`~circlecal.errors.TargetNotFound`) naming what contradicts the
    identification.
    """
    ids = [i for i in target.ids if i in assignment]
    if len(ids) < 4:
        return
    idx = [target.index_of(i) for i in ids]
    used = [assignment[i] for i in ids]
    try:
        H = fit_homography(target.centers[idx], centers[used])
    except InputError:
        return
    angles = np.zeros(len(centers)) if angles is None else np.asarray(angles, float)
    plane, radius = _plane_circles(H, np.asarray(centers, float), np.asarray(axes, float),
                                   angles)
    with np.errstate(invalid="ignore"):
        log_rel = np.log(radius[used] / target.radii[idx])
    explicit = target.layout not in GRID_LAYOUTS
    finite = np.isfinite(log_rel)
    if explicit and not finite.all():
        # a circle of the target pulls back to a circle; an ellipse whose pull-back crosses
        # the horizon of the plane the centres imply is no circle on that plane
        raise ViewRefused(f"the ellipses that fit the layout of {target.name} are not circles "
                         "on the plane their centres imply: this is not the target")
    if not finite.any():
        return
    log_rel = log_rel[finite]
    ratio = float(np.exp(np.median(log_rel)))
    if not SIZE_BAND[0] <= ratio <= SIZE_BAND[1]:
        raise ViewRefused(f"the circles that fit the layout of {target.name} are {ratio:.2f} "
                         "times its radius: this is not the target (is the target spec right?)")
    lo, hi = float(np.exp(log_rel.min())), float(np.exp(log_rel.max()))
    if explicit and not (SIZE_BAND[0] <= lo and hi <= SIZE_BAND[1]):
        # an explicit target is identified from a few centres: the sizes are the evidence
        # that the centres are its circles (a lattice's identification rests on the
        # lattice itself, and a fisheye's periphery shrinks its circles on a homography's
        # plane, so grids are not held to this)
        raise ViewRefused(f"the circles that fit the layout of {target.name} are {lo:.2f} to "
                         f"{hi:.2f} times its radius on the plane their centres imply, not "
                         "one size: this is not the target")
    others = np.setdiff1d(np.arange(len(centers)), used)
    if not len(others):
        return
    tol = _radius_tolerance(log_rel)
    alike = others[_of_target_size(radius[others], ratio, target.radii, tol)]
    if not len(alike):
        return
    if target.layout in GRID_LAYOUTS:
        spots = _continuation(target)
        near = np.linalg.norm(plane[alike][:, None] - spots[None], axis=2).min(axis=0)
        nn = float(target.spacing or 1.0)
        hits = int(np.sum(near < 0.25 * nn))
        if hits >= 3:
            raise ViewRefused(f"the grid continues beyond the target {target.name}: {hits} more "
                              "circles of its size lie where its rows and columns would go on; "
                              "the target spec is smaller than the printed grid")
        return
    import cv2

    hull = cv2.convexHull(target.centers.astype(np.float32))
    inside = [k for k in alike if cv2.pointPolygonTest(hull, tuple(map(float, plane[k])), True)
              > -float(target.radii.max())]
    if inside:
        raise ViewRefused(f"{len(inside)} more circle(s) of the size of {target.name} lie inside "
                          f"its outline, where it has none: the {len(ids)} circles that fit its "
                          "layout are part of another pattern")


def identify(ellipses, target: Target, image_size: tuple[int, int]) -> dict[str, int]:
    """Assign target ids to detected ellipses (dict id -> index).

    Parameters
    ----------
    ellipses : detected ellipses (``center``, ``axes``, ``angle``)
    target : the target
    image_size : (width, height), px

    Raises
    ------
    ViewRefused (a :class:`~circlecal.errors.TargetNotFound`) for an ambiguous view (a
    partial grid, a symmetric explicit layout, a target not distinguishable from the rest of
    the scene: :func:`check_distinguishable`); InputError for a target spec that cannot be
    identified in any view (an explicit target of fewer than 4 circles, collinear circles).
    """
    centers = np.array([e.center for e in ellipses]).reshape(-1, 2)
    axes = np.array([e.axes for e in ellipses]).reshape(-1, 2)
    angles = np.array([e.angle for e in ellipses])
    if target.layout in GRID_LAYOUTS:
        found = identify_grid(centers, axes, angles, target, *image_size)
        if found:
            check_distinguishable(found, centers, axes, target, angles)
        return found
    found = _identify_explicit(centers, axes, angles, target)
    if found:
        check_distinguishable(found, centers, axes, target, angles)
        _refuse_a_second_copy(found, centers, axes, angles, target)
    return found


def _identify_explicit(centers, axes, angles, target: Target) -> dict[str, int]:
    """The explicit (or cumcm2008) identification of these ellipses."""
    if _is_cumcm(target):
        return identify_cumcm(centers, np.sqrt(axes[:, 0] * axes[:, 1]), target)
    from .explicit import identify_explicit

    return identify_explicit(centers, axes, angles, target)


def _refuse_a_second_copy(found: dict[str, int], centers, axes, angles, target: Target) -> None:
    """Raise ViewRefused when the ellipses an explicit target's identification left over
    are a second copy of it (two boards in view, or one beside a print of it). An explicit
    target is identified from its few centres' layout, so with two copies in view it may take
    some circles of each: the layout of A, B, C of one copy and D, E of the other, shifted
    along the line A-C, is an affine image of the target's. Either way, what is left over
    then fits the layout too."""
    rest = np.setdiff1d(np.arange(len(centers)), list(found.values()))
    if len(rest) < min(4, len(target)):
        return
    try:
        again = _identify_explicit(centers[rest], axes[rest], angles[rest], target)
        if again:
            check_distinguishable(again, centers[rest], axes[rest], target, angles[rest])
    except TargetNotFound:
        return
    if len(again) >= min(4, len(target)):
        raise ViewRefused(f"two copies of {target.name!r} are in view ({len(found)} and "
                          f"{len(again)} of its circles found): which one is meant cannot be "
                          "told; cover or remove one")

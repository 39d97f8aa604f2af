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

from ..errors import InputError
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


def identify(ellipses, target: Target, image_size: tuple[int, int]) -> dict[str, int]:
    """Assign target ids to detected ellipses (dict id -> index).

    Parameters
    ----------
    ellipses : detected ellipses (``center``, ``axes``, ``angle``)
    target : the target
    image_size : (width, height), px

    Raises
    ------
    InputError for an ambiguous view (a partial grid, a symmetric explicit layout), and for
    an explicit target of fewer than 4 circles.
    """
    centers = np.array([e.center for e in ellipses]).reshape(-1, 2)
    axes = np.array([e.axes for e in ellipses]).reshape(-1, 2)
    angles = np.array([e.angle for e in ellipses])
    if target.layout in GRID_LAYOUTS:
        return identify_grid(centers, axes, angles, target, *image_size)
    if _is_cumcm(target):
        return identify_cumcm(centers, np.sqrt(axes[:, 0] * axes[:, 1]), target)
    from .explicit import identify_explicit

    return identify_explicit(centers, axes, angles, target)

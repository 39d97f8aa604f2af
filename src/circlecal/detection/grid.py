"""Identification of circle grids: symmetric, asymmetric and hexagonal, whole or in part.

Three stages, each a pure function:

1. :func:`target_lattice`: every grid circle as integer coordinates ``(a, b)`` on a lattice with
   a nearest-neighbour basis ``(u, v)``, ``v`` being ``u`` turned by +90 degrees (square
   lattices: the symmetric grid, and the asymmetric grid, which is a square lattice of spacing
   ``sqrt(2) s`` turned by 45 degrees) or +60 degrees (the hexagonal grid).
2. :func:`grow_lattice`: image ellipses -> integer lattice coordinates. A seed ellipse's own
   shape tells the local affine foreshortening of the plane (a circle images to an ellipse
   ``c + A (cos t, sin t)``), so in coordinates whitened by ``A^-1`` its neighbours form the
   lattice's true shape and the nearest-neighbour basis is found without guessing. The lattice
   then grows outwards; each new point is predicted by an affine map fitted to the already
   assigned points around it, so perspective and lens distortion, which bend the grid globally,
   stay small locally. Where an ellipse lies near but not at that prediction (a steep view,
   whose spacing changes too fast for an affine map), a homography of the same points predicts
   again. A new point must have its neighbour's size and shape, or continue their trend from
   the point behind (perspective changes both steadily).
3. :func:`place_lattice`: the grown coordinates are a rotated and shifted copy of a subset of the
   target's. Every rotation of the lattice and every shift that puts all the grown points on
   target circles is a candidate. A candidate that predicts a target circle well inside the image
   where no ellipse was found is contradicted by the image; when even the least contradicted
   candidate is contradicted at more than a few places and no other at twice as many, the
   grown points are no view of the target (a growth that slipped by a spacing) and are
   refused (circles hidden by glare or an occluder contradict the true placement alone
   little). If the survivors differ only by a
   symmetry of the whole target (a full 7x6 grid turned by 180 degrees looks the same), the one
   nearest the upright view is taken (the target's +x axis nearest the image's +x axis, as
   OpenCV orders grids); otherwise the assignment is ambiguous and refused.

Only views of the print's front are accepted: the orientation of the basis is fixed by the
image's y-down frame (seen from the front, target +y points up when +x points right).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ViewRefused
from ..homography import apply_homography, fit_homography
from ..targets import Target

#: A grid point is accepted when an ellipse centre lies this close to its prediction, as a
#: fraction of the local spacing.
MATCH_TOLERANCE = 0.3
#: Neighbouring circles of one grid differ in apparent size by less than this factor.
MAX_SIZE_RATIO = 1.6
#: Neighbouring circles of one grid image with nearly the same shape (perspective changes
#: slowly): the distance of their unit-determinant shape matrices (:func:`shape_distance`)
#: stays below this. An ellipse of aspect 1.1 against one of 1.6 differs by 0.53; aspect 4
#: against 5 (a steep view at a fisheye's edge) by 0.32.
MAX_SHAPE_CHANGE = 0.35
#: Most seeds tried before giving up on a bigger lattice.
MAX_SEEDS = 8
#: A placement of the grown lattice may predict at most this many target circles well inside
#: the image where no ellipse was found (glare, a shadow or an occluder hides a few), or this
#: share of the grown circles' number, whichever is more; beyond, the view is refused ...
MAX_CONTRADICTIONS = 3
MAX_CONTRADICTION_SHARE = 0.25
#: ... unless every other placement (no symmetry of it) is contradicted at this many times as
#: many places: circles hidden by glare or an occluder, and nothing else, are missing.
CLEAR_WIN = 2.0


@dataclass(frozen=True)
class Lattice:
    """A grid target as a lattice.

    Attributes
    ----------
    basis : (2, 2) rows u and v, mm, target frame; v is u turned by ``turn`` radians
    origin : (2,) mm, the target position of lattice point (0, 0)
    coords : (N, 2) int, lattice coordinates of the target's circles, in target order
    turn : float, radians, pi/2 (square lattices) or pi/3 (hexagonal)
    """

    basis: np.ndarray
    origin: np.ndarray
    coords: np.ndarray
    turn: float

    @property
    def rotations(self) -> list[np.ndarray]:
        """The lattice's rotations as integer 2x2 matrices acting on coordinate columns."""
        step = (np.array([[0, -1], [1, 0]]) if np.isclose(self.turn, np.pi / 2)
                else np.array([[0, -1], [1, 1]]))  # (a, b) -> (-b, a + b): +60 degrees
        out, g = [], np.eye(2, dtype=int)
        for _ in range(round(2 * np.pi / self.turn)):
            out.append(g)
            g = step @ g
        return out

    @property
    def neighbours(self) -> np.ndarray:
        """Lattice offsets tried while growing: nearest neighbours and the next ring."""
        if np.isclose(self.turn, np.pi / 2):
            return np.array([(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (-1, -1),
                             (1, -1)])
        return np.array([(1, 0), (0, 1), (-1, 1), (-1, 0), (0, -1), (1, -1), (1, 1), (-1, 2),
                         (-2, 1), (-1, -1), (1, -2), (2, -1)])


def target_lattice(target: Target) -> Lattice:
    """The lattice description of a grid target (docs/FORMATS.md's three layouts)."""
    s = target.spacing
    if target.layout == "symmetric":
        basis, turn = np.array([[s, 0.0], [0.0, s]]), np.pi / 2
    elif target.layout == "asymmetric":
        basis, turn = np.array([[s, -s], [s, s]]), np.pi / 2
    elif target.layout == "hexagonal":
        basis, turn = np.array([[s, 0.0], [s / 2, s * np.sqrt(3) / 2]]), np.pi / 3
    else:
        raise InputError(f"{target.name!r} is not a grid target")
    origin = target.centers[0]
    ab = np.linalg.solve(basis.T, (target.centers - origin).T).T
    coords = np.rint(ab).astype(int)
    if np.abs(ab - coords).max() > 1e-6:  # cannot happen for FORMATS.md's layouts
        raise InputError(f"the circles of {target.name!r} are not on a lattice")
    return Lattice(basis, origin, coords, turn)


def _whitening(axes, angle) -> np.ndarray:
    """A^-1 for the ellipse c + A (cos t, sin t), A = R(angle) diag(a, b)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.diag(1.0 / np.asarray(axes, float)) @ np.array([[c, s], [-s, c]])


class _Nearest:
    """Nearest ellipse centres by brute force: a grid has at most a few hundred circles, and
    this keeps scipy.spatial's import (a quarter of a second) off the detection path."""

    def __init__(self, points: np.ndarray):
        self.points = np.asarray(points, float)
        self._x, self._y = self.points[:, 0].copy(), self.points[:, 1].copy()

    def query(self, xy, k: int = 1):
        if k == 1:
            # squared distances: one pass per axis, no norm call (this runs per grid step)
            dx, dy = self._x - float(xy[0]), self._y - float(xy[1])
            d2 = dx * dx + dy * dy
            j = int(np.argmin(d2))
            return math.sqrt(d2[j]), j
        d = np.linalg.norm(self.points - np.asarray(xy, float), axis=1)
        order = np.argsort(d, kind="stable")[:k]
        return d[order], order


def _seed_basis(k: int, centers, axes, angles, tree, turn: float):
    """Image basis vectors (e1, e2) at ellipse k, or None.

    In coordinates whitened by the seed ellipse the lattice is (locally) similar to the true one.
    e1 is the nearest neighbour; e2 the neighbour nearest to e1 turned by -turn (the target's
    +turn seen from the front in the image's y-down frame).
    """
    W = _whitening(axes[k], angles[k])
    nn = min(12, len(centers))
    _, idx = tree.query(centers[k], k=nn)
    idx = [i for i in np.atleast_1d(idx) if i != k and i < len(centers)]
    if len(idx) < 2:
        return None
    d = centers[idx] - centers[k]
    w = d @ W.T
    r = np.linalg.norm(w, axis=1)
    first = int(np.argmin(r))
    c, s = np.cos(-turn), np.sin(-turn)
    want = np.array([[c, -s], [s, c]]) @ w[first]
    miss = np.linalg.norm(w - want, axis=1)
    second = int(np.argmin(miss))
    if second == first or miss[second] > 0.35 * r[first]:
        return None
    return d[first], d[second]


#: The 5x5 window of :func:`_predict`: offsets and weights w = 1 / (1 + L1 distance), squared.
_WINDOW = tuple((da, db, (1.0 / (1.0 + abs(da) + abs(db))) * (1.0 / (1.0 + abs(da) + abs(db))))
                for da in range(-2, 3) for db in range(-2, 3))
_WINDOW_WEIGHTS = tuple(sorted({w for _, _, w in _WINDOW}))
#: Lattice point (a, b)'s key in the growth: a * _KEY_STRIDE + b (one integer per point while
#: |b| stays below half the stride: a growth spans at most a few hundred points).
_KEY_STRIDE = 1 << 20
#: ... the window's offsets as keys, each with its weight's place in ``_WINDOW_WEIGHTS``
_WINDOW_KEYS = tuple((da * _KEY_STRIDE + db, _WINDOW_WEIGHTS.index(w)) for da, db, w in _WINDOW)


#: det N of :func:`_predict`'s normal equations below this: the window's points are on a line.
_PREDICT_DET_MIN = 1e-8


def _predict(q, members: list, seed_affine) -> tuple[float, ...]:
    """Image position (x, y) of lattice point q from the assigned points near it (local
    affine), and the affine map's linear part ``(dx/da, dx/db, dy/da, dy/db)`` (px per
    lattice step), from which a circle's image shape there follows.

    The affine map is fitted by weighted least squares to the assigned points of q's 5x5
    window, ``members`` as (a, b, w, x, y): lattice coordinates, weight, image position, the
    nearest weighted most (w = 1 / (1 + L1 distance), squared in the normal equations): the
    grid's bending is a second-order effect. Its 3x3 normal equations are summed and solved
    in plain floats: there are at most 24 points, where numpy's per-call cost would dominate.
    """
    qa, qb = q
    # plain local floats: W, Wa, Wb, Waa, Wab, Wbb and the right-hand sides W x, Wa x, Wb x,
    # W y, Wa y, Wb y
    sw = swa = swb = swaa = swab = swbb = 0.0
    rx = rax = rbx = ry = ray = rby = 0.0
    for a, b, w, x, y in members:
        wa, wb = w * a, w * b
        sw += w
        swa += wa
        swb += wb
        swaa += wa * a
        swab += wa * b
        swbb += wb * b
        rx += w * x
        rax += wa * x
        rbx += wb * x
        ry += w * y
        ray += wa * y
        rby += wb * y
    if len(members) >= 4:
        # the prediction is (qa, qb, 1) N^-1 r per image axis: with N symmetric, solve
        # N v = (qa, qb, 1) once by the adjugate and take v . r for x and for y
        n00, n01, n02, n11, n12, n22 = swaa, swab, swa, swbb, swb, sw
        c00 = n11 * n22 - n12 * n12
        c01 = n02 * n12 - n01 * n22
        c02 = n01 * n12 - n02 * n11
        c11 = n00 * n22 - n02 * n02
        c12 = n01 * n02 - n00 * n12
        c22 = n00 * n11 - n01 * n01
        det = n00 * c00 + n01 * c01 + n02 * c02
        # An affine map needs lattice points not all on one line. N is the weighted sum of
        # (a, b, 1)(a, b, 1)^T, so det N = sum over triples of w_i w_j w_k (twice the area of
        # their triangle)^2: 0 on one line, else at least (1 / 25)^3 (integer coordinates,
        # weights at least 1 / 25); the sums' rounding leaves under 1e-11 where it is 0
        if det > _PREDICT_DET_MIN:
            v0 = (c00 * qa + c01 * qb + c02) / det
            v1 = (c01 * qa + c11 * qb + c12) / det
            v2 = (c02 * qa + c12 * qb + c22) / det
            # the map's slopes: the first two rows of N^-1 r, per image axis
            return (v0 * rax + v1 * rbx + v2 * rx, v0 * ray + v1 * rby + v2 * ry,
                    (c00 * rax + c01 * rbx + c02 * rx) / det,
                    (c01 * rax + c11 * rbx + c12 * rx) / det,
                    (c00 * ray + c01 * rby + c02 * ry) / det,
                    (c01 * ray + c11 * rby + c12 * ry) / det)
    e1, e2, origin = seed_affine
    return (float(origin[0] + q[0] * e1[0] + q[1] * e2[0]),
            float(origin[1] + q[0] * e1[1] + q[1] * e2[1]),
            float(e1[0]), float(e2[0]), float(e1[1]), float(e2[1]))


#: Fewest window points for :func:`_quadratic_slopes` (six coefficients per image axis, and
#: two to spare).
QUADRATIC_MIN_POINTS = 8


def _quadratic_slopes(q, members: list) -> tuple[float, ...] | None:
    """The slopes ``(dx/da, dx/db, dy/da, dy/db)`` at lattice point q of the second-order
    map fitted to the window's assigned points (``members`` as in :func:`_predict`), or None
    where they do not fix one.

    In coordinates centred on q, ``x = c + A da + B db + C da^2 + D da db + E db^2``, so the
    slopes at q are A and B: a lens that bends the grid strongly (a fisheye's edge) turns the
    lattice's local map within a window, which an affine fit averages, worst at a window that
    lies to one side of q (a grid's corner)."""
    if len(members) < QUADRATIC_MIN_POINTS:
        return None
    m = np.array(members, float)
    da, db, w = m[:, 0] - q[0], m[:, 1] - q[1], np.sqrt(m[:, 2])
    X = np.column_stack([np.ones_like(da), da, db, da * da, da * db, db * db]) * w[:, None]
    coef, _, rank, _ = np.linalg.lstsq(X, m[:, 3:5] * w[:, None], rcond=None)
    if rank < 6:
        return None
    return (float(coef[1, 0]), float(coef[2, 0]), float(coef[1, 1]), float(coef[2, 1]))


def _affine_shape(slopes, gram_inverse) -> list[float] | None:
    """The unit-determinant shape (as :func:`ellipse_shapes`' 4 entries) of a circle's image
    under a local affine map with linear part ``M`` (``slopes`` = dx/da, dx/db, dy/da,
    dy/db): lattice coordinates are ``X = B^T (a, b)`` on the target (B: the basis rows, mm),
    so the image of a circle of radius r is ``M B^-T r (cos t, sin t)``, whose matrix is
    ``M (B B^T)^-1 M^T``. None where the map is degenerate."""
    m00, m01, m10, m11 = slopes
    g00, g01, g11 = gram_inverse
    # E = M G M^T with G symmetric
    a0, a1 = m00 * g00 + m01 * g01, m00 * g01 + m01 * g11
    b0, b1 = m10 * g00 + m11 * g01, m10 * g01 + m11 * g11
    return _unit_shape(a0 * m00 + a1 * m01, a0 * m10 + a1 * m11, b0 * m10 + b1 * m11)


def _unit_shape(e00: float, e01: float, e11: float) -> list[float] | None:
    """The symmetric matrix ``[[e00, e01], [e01, e11]]`` scaled to unit determinant, as
    :func:`ellipse_shapes`' 4 entries, or None where it is no ellipse's (not positive
    definite)."""
    det = e00 * e11 - e01 * e01
    if not (det > 0 and e00 > 0):
        return None
    k = 1.0 / math.sqrt(det)
    return [e00 * k, e01 * k, e01 * k, e11 * k]


def _looks_mapped(shape_j, q, members: list, slopes, gram_inverse) -> bool:
    """Whether an ellipse's shape is the one the local map of the grown lattice predicts
    at lattice point q: from the affine map's ``slopes`` (:func:`_predict`), else from the
    window's second-order map (:func:`_quadratic_slopes`). A lens that bends the grid
    strongly (a fisheye's edge) turns and flattens neighbouring ellipses faster than the
    neighbour's shape allows; the map's prediction follows them."""
    want = _affine_shape(slopes, gram_inverse)
    if want is not None and shape_distance(shape_j, want) <= MAX_SHAPE_CHANGE:
        return True
    slopes = _quadratic_slopes(q, members)
    want = None if slopes is None else _affine_shape(slopes, gram_inverse)
    return want is not None and shape_distance(shape_j, want) <= MAX_SHAPE_CHANGE


def _predict_projective(members: list):
    """The homography fitted to the assigned points of a window, ``members`` as in
    :func:`_predict` (lattice coordinates to image positions), as a function of a lattice
    point giving its image position (x, y), or None where the points do not fix one."""
    # (each assigned point is a member of a window once)
    src = np.array([(a, b) for a, b, _, _, _ in members], float)
    dst = np.array([(x, y) for _, _, _, x, y in members])
    try:
        H = fit_homography(src, dst)
    except InputError:
        return lambda q: None

    def at(q):
        x, y = apply_homography(H, np.array([q], float))[0]
        return (float(x), float(y)) if math.isfinite(x) and math.isfinite(y) else None

    return at


def ellipse_shapes(axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Each ellipse's shape without its size: ``R diag(a/b, b/a) R^T`` (unit determinant),
    (N, 2, 2)."""
    r = axes[:, 0] / axes[:, 1]
    c, s = np.cos(angles), np.sin(angles)
    out = np.empty((len(axes), 2, 2))
    out[:, 0, 0] = r * c * c + s * s / r
    out[:, 1, 1] = r * s * s + c * c / r
    out[:, 0, 1] = out[:, 1, 0] = (r - 1 / r) * c * s
    return out


_SQRT2 = math.sqrt(2.0)


def shape_distance(u, v) -> float:
    """The distance of two unit-determinant shapes (as the 4 entries of
    :func:`ellipse_shapes`' matrices): the affine-invariant metric of positive definite
    matrices, ``|| log(U^-1/2 V U^-1/2) ||_F``.

    The eigenvalues of ``U^-1 V`` are ``l`` and ``1 / l`` (both determinants are 1) with
    ``l + 1 / l = tr(adj(U) V)``, so the distance is ``sqrt(2) acosh(tr / 2)``: for shapes of
    one orientation and aspects ``r1``, ``r2``, ``sqrt(2) |ln(r2 / r1)|``. It depends on the
    ratio of the aspects, not their difference, so a steep view's elongated ellipses (aspect 4
    and 5 beside each other) are as alike as a near-frontal view's (1.1 and 1.375); the
    Frobenius distance would call the first pair three times as different.

    >>> round(shape_distance([1.0, 0.0, 0.0, 1.0], [2.0, 0.0, 0.0, 0.5]), 4)  # sqrt(2) ln 2
    0.9803
    """
    half = 0.5 * (u[3] * v[0] - u[1] * v[2] - u[2] * v[1] + u[0] * v[3])
    return _SQRT2 * math.acosh(half) if half > 1.0 else 0.0


def _extrapolated_shape(ref, behind):
    """The shape one step beyond ``ref`` along the trend from ``behind`` (``2 ref -
    behind``, brought back to unit determinant), or None where that is no ellipse."""
    return _unit_shape(2 * ref[0] - behind[0], 2 * ref[1] - behind[1],
                       2 * ref[3] - behind[3])


def grow_lattice(centers: np.ndarray, axes: np.ndarray, angles: np.ndarray, lattice: Lattice,
                 seed: int) -> dict[tuple[int, int], int]:
    """Grow a lattice from one seed ellipse.

    Parameters
    ----------
    centers : (N, 2) ellipse centres, px
    axes : (N, 2) semi-axes, px
    angles : (N,) radians
    lattice : the target's lattice (its turn and neighbour offsets)
    seed : index of the seed ellipse

    Returns
    -------
    dict lattice coordinates (a, b) -> ellipse index; coordinates relative to the seed, in a
    basis that equals the target's up to a lattice rotation.
    """
    tree = _Nearest(centers)
    basis = _seed_basis(seed, centers, axes, angles, tree, lattice.turn)
    if basis is None:
        return {(0, 0): seed}
    seed_affine = (basis[0], basis[1], centers[seed])
    # (B B^T)^-1 of the target's lattice basis (mm^-2), for the circles' predicted shapes
    gram = lattice.basis @ lattice.basis.T
    gi = np.linalg.inv(gram)
    gram_inverse = (float(gi[0, 0]), float(gi[0, 1]), float(gi[1, 1]))
    size = np.sqrt(axes[:, 0] * axes[:, 1]).tolist()
    # each shape's four entries as plain floats (:func:`shape_distance` runs per grid step)
    shape = ellipse_shapes(axes, angles).reshape(-1, 4).tolist()
    # Lattice points are keyed by one integer, a * _KEY_STRIDE + b (a neighbour's key is the
    # point's plus its offset's): the growth looks points up thousands of times, and an
    # integer's sum and hash cost less than a tuple's
    assigned: dict[int, tuple[float, float]] = {}
    index: dict[int, int] = {}  # key -> ellipse, in the order assigned
    coords: dict[int, tuple[int, int]] = {}  # key -> (a, b)
    used: set[int] = set()
    tried: dict[int, int] = {}
    offsets = [(int(a) * _KEY_STRIDE + int(b), (int(a), int(b))) for a, b in lattice.neighbours]
    # members_of[key]: the assigned points in that point's 5x5 window, (a, b, weight, x, y),
    # kept up to date as points are assigned; their number is its support
    members_of: defaultdict[int, list] = defaultdict(list)
    xy_of = centers.tolist()  # plain floats: numpy scalars cost more than the arithmetic

    def assign(q, key, j):
        j = int(j)
        x, y = xy_of[j]
        assigned[key] = (x, y)
        index[key] = j
        coords[key] = q
        used.add(j)
        a, b = q
        # one member tuple per distinct weight of the window, shared by its offsets
        member = [(a, b, w, x, y) for w in _WINDOW_WEIGHTS]
        for dk, k in _WINDOW_KEYS:
            members_of[key + dk].append(member[k])

    assign((0, 0), 0, seed)
    # Each pass visits the assigned points in the order they were assigned (those of this
    # pass in the next); a point all of whose neighbours are assigned has nothing left to
    # try, now or in any later pass, and is no longer visited.
    visit: list[int] = []
    seen = 0  # points of ``index`` (in its order) already in ``visit``
    frontier = True
    while frontier:
        frontier = False
        keys = list(index)
        visit += keys[seen:]
        seen = len(keys)
        still = []
        for kp in visit:
            filled = 0
            for dk, off in offsets:
                kq = kp + dk
                if kq in index:
                    filled += 1
                    continue
                members = members_of.get(kq, ())
                support = len(members)
                if tried.get(kq, -1) >= support:
                    continue  # nothing new to predict it from
                tried[kq] = support
                p = coords[kp]
                q = (p[0] + off[0], p[1] + off[1])
                pred = _predict(q, members, seed_affine)
                xy = pred[:2]
                if not (math.isfinite(xy[0]) and math.isfinite(xy[1])):
                    continue
                # local spacing: distance to the nearest assigned lattice neighbour's prediction
                ref = index[kp]
                rx, ry = assigned[kp]
                step = math.hypot(xy[0] - rx, xy[1] - ry) / max(math.hypot(*off), 1.0)
                dist, j = tree.query(xy)
                if MATCH_TOLERANCE * step < dist <= 2 * MATCH_TOLERANCE * step and \
                        support >= 6:
                    # an ellipse near, not at, the affine prediction: under strong perspective
                    # (a steep view, the near side) the spacing changes too fast for an affine
                    # map, which a homography of the same points follows
                    xy = _predict_projective(members)(q)
                    if xy is None:
                        continue
                    step = math.hypot(xy[0] - rx, xy[1] - ry) / max(math.hypot(*off), 1.0)
                    dist, j = tree.query(xy)
                if j in used or dist > MATCH_TOLERANCE * step:
                    continue
                # the neighbour's size and shape, or their trend along the step: from the
                # point behind p, perspective changes them steadily (a steep view's near side)
                ratio = size[j] / size[ref]
                # (or the shape the local map of the lattice predicts there: a strongly
                # bending lens's, :func:`_looks_mapped`)
                alike = 1 / MAX_SIZE_RATIO < ratio < MAX_SIZE_RATIO and (
                    shape_distance(shape[j], shape[ref]) <= MAX_SHAPE_CHANGE or
                    _looks_mapped(shape[j], q, members, pred[2:], gram_inverse))
                if not alike:
                    behind = index.get(kp - dk)
                    if behind is None or not (
                            1 / MAX_SIZE_RATIO < ratio * size[behind] / size[ref] <
                            MAX_SIZE_RATIO or 1 / MAX_SIZE_RATIO < ratio < MAX_SIZE_RATIO):
                        continue
                    if shape_distance(shape[j], shape[ref]) > MAX_SHAPE_CHANGE:
                        trend = _extrapolated_shape(shape[ref], shape[behind])
                        if (trend is None or shape_distance(shape[j], trend) >
                                MAX_SHAPE_CHANGE) and not _looks_mapped(
                                    shape[j], q, members, pred[2:], gram_inverse):
                            continue  # not the neighbour's shape: clutter, or a corrupted fit
                assign(q, kq, j)
                frontier = True
            if filled < len(offsets):
                still.append(kp)
        visit = still
    return {coords[k]: j for k, j in index.items()}


@dataclass(frozen=True)
class Placement:
    """A candidate assignment of grown lattice points to target circles."""

    rotation: np.ndarray
    shift: np.ndarray
    assignment: dict[int, int]  # target circle index -> ellipse index


def _fits(lattice: Lattice, grown: dict, max_extra: int = 0) -> list[Placement]:
    """Every rotation and shift putting all grown points, or all but at most ``max_extra``,
    onto target circles (those with the most points on the target; the others are dropped).

    The target's coordinates are rasterised into an occupancy array, so each candidate shift is
    one vectorised lookup. With ``max_extra = 0`` only shifts that keep the grown points'
    bounding box inside the target's are tried. Clutter of a circle's size that happens to sit
    where the lattice continues beyond the target (a mark, a dot of a second pattern) joins the
    grown lattice, and then no placement takes every point: a few such points are forgiven
    with ``max_extra``, more is a different grid.
    """
    tc = lattice.coords
    lo, hi = tc.min(axis=0), tc.max(axis=0)
    occupancy = np.full(tuple(hi - lo + 1), -1, dtype=int)
    occupancy[tuple((tc - lo).T)] = np.arange(len(tc))
    pts = np.array(list(grown.keys()))
    ell = list(grown.values())
    best, out = len(pts) - max_extra, []
    for g in lattice.rotations:
        rot = pts @ g.T
        rlo, rhi = rot.min(axis=0), rot.max(axis=0)
        a_lo, b_lo = (lo - rlo) if max_extra == 0 else (lo - rhi)
        a_hi, b_hi = (hi - rhi) if max_extra == 0 else (hi - rlo)
        for sa in range(a_lo, a_hi + 1):
            for sb in range(b_lo, b_hi + 1):
                q = rot + np.array([sa, sb]) - lo
                inside = np.all((q >= 0) & (q < occupancy.shape), axis=1)
                idx = np.full(len(q), -1)
                idx[inside] = occupancy[q[inside, 0], q[inside, 1]]
                keep = idx >= 0
                n = int(keep.sum())
                if n < best:
                    continue
                if n > best:
                    best, out = n, []
                out.append(Placement(g, np.array([sa, sb]),
                                     dict(zip(idx[keep].tolist(),
                                              [e for e, k in zip(ell, keep) if k]))))
    return out


def _predicted_inside(target: Target, found: dict[int, int], centers, width, height,
                      margin: float) -> tuple[np.ndarray, set[int]]:
    """Homography target -> image from the found circles; which missing circles it puts well
    inside the image (their whole outline ``margin`` px from the border) with no ellipse
    there: no ellipse centre within the predicted outline's smaller half-extent of its
    centre. A missing circle at whose place an ellipse was found but not grown into the
    lattice (a steep view's fast-changing spacing) contradicts nothing: counted as missing,
    it made the true placement look worse than a wrong one that puts its circles off the
    image."""
    src = target.centers[list(found)]
    dst = centers[list(found.values())]
    H = fit_homography(src, dst)
    missing = np.array([n for n in range(len(target)) if n not in found], dtype=int)
    if len(missing) == 0:
        return H, set()
    t = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = np.column_stack([np.cos(t), np.sin(t)])
    outline = apply_homography(H, (target.centers[missing, None] + target.radii[missing, None,
                                                                                None] * ring
                                   ).reshape(-1, 2)).reshape(len(missing), len(t), 2)
    with np.errstate(invalid="ignore"):
        lo, hi = outline.min(axis=1), outline.max(axis=1)
        inside = np.all(np.isfinite(outline), axis=(1, 2)) & np.all(lo > margin, axis=1) & \
            (hi[:, 0] < width - 1 - margin) & (hi[:, 1] < height - 1 - margin)
        middle = apply_homography(H, target.centers[missing])
        reach = 0.5 * np.min(hi - lo, axis=1)
        gap = np.linalg.norm(middle[:, None] - centers[None], axis=2).min(axis=1)
        inside &= ~(gap <= reach)
    return H, set(missing[inside].tolist())


def _is_symmetry(lattice: Lattice, a: Placement, b: Placement) -> bool:
    """True when the two placements differ by a map taking the whole target onto itself."""
    # x -> g_b g_a^-1 (x - s_a) + s_b maps a's target coordinates to b's
    g = b.rotation @ np.round(np.linalg.inv(a.rotation)).astype(int)
    mapped = (lattice.coords - a.shift) @ g.T + b.shift
    return {tuple(c) for c in mapped} == {tuple(c) for c in lattice.coords}


def _upright_angle(H: np.ndarray, target: Target) -> float:
    """|angle| between the image of the target's +x axis at its centre and the image +x axis."""
    c = target.centers.mean(axis=0)
    p = apply_homography(H, np.array([c, c + np.array([1.0, 0.0])]))
    d = p[1] - p[0]
    return abs(np.arctan2(d[1], d[0]))


def place_lattice(target: Target, lattice: Lattice, grown: dict, centers: np.ndarray,
                  width: int, height: int, margin: float = 3.0) -> dict[str, int]:
    """Target ids for a grown lattice (dict id -> ellipse index).

    Raises
    ------
    ViewRefused (a :class:`~circlecal.errors.TargetNotFound`) when the grown points fit the
    target nowhere, in several places that the image cannot tell apart, or only where the
    image contradicts the placement (more than ``MAX_CONTRADICTIONS``, or
    ``MAX_CONTRADICTION_SHARE`` of the grown points' number, of the target's circles predicted
    well inside the image with no ellipse there), unless every other placement is
    contradicted at ``CLEAR_WIN`` times as many places.
    """
    cands = _fits(lattice, grown) or _fits(lattice, grown, max(1, len(grown) // 20))
    if not cands:
        raise ViewRefused(f"found a grid of {len(grown)} circles, but it does not fit the "
                          f"{target.grid_shape[0]}x{target.grid_shape[1]} {target.layout} grid "
                          f"of {target.name!r}")
    scored = []
    for c in cands:
        try:
            H, inside = _predicted_inside(target, c.assignment, centers, width, height, margin)
        except InputError:  # collinear points: no homography, nothing to contradict
            H, inside = None, set()
        scored.append((len(inside), c, H))
    best = min(s[0] for s in scored)
    alive = [s for s in scored if s[0] == best]
    # (placements that each take every target circle onto the same ellipses differ by a map
    # of the whole target onto itself: a symmetry, with nothing to test)
    whole = all(len(s[1].assignment) == len(target) for s in alive)
    if not whole and any(not _is_symmetry(lattice, alive[0][1], s[1]) for s in alive[1:]):
        raise ViewRefused(f"{len(grown)} circles of {target.name!r} found, but the grid is only "
                          f"partly visible and its position on the target is ambiguous "
                          f"({len(alive)} placements fit)")
    # (the others: placements that are no symmetry of the chosen one, which share its count)
    runner = min((s[0] for s in scored if s[0] > best), default=np.inf)
    if best > max(MAX_CONTRADICTIONS, MAX_CONTRADICTION_SHARE * len(grown)) and \
            runner < CLEAR_WIN * best:
        # every placement predicts many circles where the image has none, and none by far
        # the fewest: the grown points are no view of this grid (a growth that slipped by a
        # spacing, or another pattern), and the least contradicted placement would be a
        # guess. (Circles hidden by glare or an occluder contradict only the true placement
        # little; any other, much more.)
        raise ViewRefused(f"found a grid of {len(grown)} circles, but every placement on "
                          f"{target.name!r} predicts at least {best} more circles well inside "
                          "the image where none was found")
    if len(alive) > 1 and all(s[2] is not None for s in alive):
        alive.sort(key=lambda s: _upright_angle(s[2], target))
    chosen = alive[0][1]
    return {target.ids[n]: e for n, e in chosen.assignment.items()}


def identify_grid(centers: np.ndarray, axes: np.ndarray, angles: np.ndarray, target: Target,
                  width: int, height: int) -> dict[str, int]:
    """Assign a grid target's ids to ellipses (dict id -> ellipse index).

    Parameters
    ----------
    centers, axes, angles : the ellipses (px, px, radians)
    target : a grid target
    width, height : image size, px (for the visibility argument of :func:`place_lattice`)
    """
    lattice = target_lattice(target)
    n = len(centers)
    if n == 0:
        return {}
    if n == 1:
        grown = {(0, 0): 0}
    else:
        grown = {}
        for seed in _seeds(centers, axes)[:MAX_SEEDS]:
            g = grow_lattice(centers, axes, angles, lattice, int(seed))
            if len(g) > len(grown):
                grown = g
            if len(grown) >= min(len(target), 0.9 * n):
                break
    if len(grown) < min(4, len(target)):
        return {}
    found = place_lattice(target, lattice, grown, centers, width, height)
    _refuse_a_second_copy(found, centers, axes, angles, target, lattice, width, height)
    return found


def _seeds(centers: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Ellipse indices in the order they are tried as seeds: the most typical size first, and
    among equals the nearest the ellipses' median position."""
    size = np.sqrt(axes[:, 0] * axes[:, 1])
    typical = np.abs(np.log(size / np.median(size)))
    spread = np.linalg.norm(centers - np.median(centers, axis=0), axis=1)
    return np.lexsort((spread, np.round(typical, 1)))


#: Seeds tried among the ellipses left over by an identification, for a second copy.
SECOND_COPY_SEEDS = 2


def _refuse_a_second_copy(found: dict[str, int], centers, axes, angles, target: Target,
                          lattice: Lattice, width: int, height: int) -> None:
    """Raise ViewRefused when the ellipses left over by an identification hold a second copy
    of the grid of at least half its circles (two identical boards in view). Either copy is
    a view of "the" target, so a stereo pair or a rig could take one in one camera and the
    other in the next: a relative pose between two boards, not between the cameras."""
    need = max(4, len(target) // 2)
    rest = np.setdiff1d(np.arange(len(centers)), list(found.values()))
    if len(rest) < need:
        return
    c, a, t = centers[rest], axes[rest], angles[rest]
    for seed in _seeds(c, a)[:SECOND_COPY_SEEDS]:
        g = grow_lattice(c, a, t, lattice, int(seed))
        if len(g) < need:
            continue
        try:
            place_lattice(target, lattice, g, c, width, height)
        except InputError:
            continue
        raise ViewRefused(f"two copies of {target.name!r} are in view ({len(found)} and "
                          f"{len(g)} of its circles found): which one is meant cannot be told; "
                          "cover or remove one")

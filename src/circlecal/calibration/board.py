"""The board's own shape: how far each circle lies off the nominal target plane.

A printed board is not flat, nor printed exactly as specified. Left out, its shape goes into
the intrinsics and poses. Every shape model here is linear in its parameters ``p``: the height
of circle i off the nominal plane (mm, along the board's +z) is ``z_i = B_i p``, and the slope
of the board under it is ``(Sx_i p, Sy_i p)``. Models:

- ``flat``: no parameters, the nominal plane (the classic assumption).
- ``warp``: a paraboloid along the board's x and y, as mrcal's board deformation,
  ``z = c_x (1 - u^2) + c_y (1 - v^2)``, with ``u = (x - x_mid) / x_half`` and
  ``v = (y - y_mid) / y_half`` over the circles' centres: zero at the edges of the
  pattern, ``c_x + c_y`` at its middle. Two parameters, with no gauge freedom (a plane is
  not a paraboloid).
- ``free``: one height per circle, each circle a flat disc at its own height (in the spirit of
  OpenCV's calibrateCameraRO, here along the normal, where real boards err). Heights along a
  plane ``a + b x + c y`` are a rigid motion of the board (to first order), which the poses
  absorb: that gauge is fixed by keeping the heights orthogonal to ``1, x, y``, so they are
  the circles' deviations from their best-fitting plane, and ``N - 3`` parameters remain.

>>> basis = board_basis("warp", ["a", "b", "c"], np.array([[0.0, 0], [100, 0], [50, 50]]))
>>> basis.heights(np.array([0.5, 0.0])).tolist()  # c_x = 0.5 mm: the middle bulges
[0.0, 0.0, 0.5]
>>> float(board_basis("free", list("abcd"), np.array([[0.0, 0], [1, 0], [0, 1], [1, 1]]))
...       .height.shape[1])
1.0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

#: Board models; ``auto`` is ``warp`` with at least :data:`MIN_WARP_VIEWS` views, else flat.
BOARD_MODELS = ("auto", "flat", "warp", "free")
MIN_WARP_VIEWS = 6
#: The surface of :meth:`BoardShape.height_at` follows the warp out to |u|, |v| = 2.
WARP_REACH = 2.0


def resolve_board(model: str, views: int) -> str:
    """The board model ``auto`` stands for with this many views (others are themselves)."""
    if model not in BOARD_MODELS:
        raise InputError(f"unknown board model {model!r}; expected one of "
                         + ", ".join(BOARD_MODELS))
    if model == "auto":
        return "warp" if views >= MIN_WARP_VIEWS else "flat"
    return model


@dataclass(frozen=True)
class BoardBasis:
    """The linear shape model of one board.

    Attributes
    ----------
    model : ``flat``, ``warp`` or ``free``
    ids : the circles it covers, in order
    xy : (N, 2) their nominal positions, mm
    height : (N, P) dz_i / dp, so heights are ``height @ p`` (mm)
    slope_x, slope_y : (N, P) d(dz/dx)_i / dp and d(dz/dy)_i / dp (mm per mm)
    names : (P,) parameter names
    extent : (x_mid, x_half, y_mid, y_half) mm, the warp's normalisation
    """

    model: str
    ids: tuple[str, ...]
    xy: np.ndarray
    height: np.ndarray
    slope_x: np.ndarray
    slope_y: np.ndarray
    names: tuple[str, ...]
    extent: tuple[float, float, float, float]

    @property
    def size(self) -> int:
        return len(self.names)

    def heights(self, p: np.ndarray) -> np.ndarray:
        """(N,) heights off the nominal plane, mm."""
        return self.height @ np.asarray(p, float) if self.size else np.zeros(len(self.ids))

    def points(self, p: np.ndarray, index: np.ndarray) -> np.ndarray:
        """(M, 3) target-frame positions of the circles ``index`` (rows of ``ids``), mm."""
        idx = np.asarray(index, int)
        return np.column_stack([self.xy[idx], self.heights(p)[idx]])

    def normals(self, p: np.ndarray, index: np.ndarray) -> np.ndarray:
        """(M, 3) upward normals of the board under the circles ``index`` (target frame,
        not normalised): ``(-dz/dx, -dz/dy, 1)``."""
        idx = np.asarray(index, int)
        if not self.size:
            return np.tile([0.0, 0.0, 1.0], (len(idx), 1))
        p = np.asarray(p, float)
        return np.column_stack([-(self.slope_x @ p)[idx], -(self.slope_y @ p)[idx],
                                np.ones(len(idx))])


def _warp_uv(xy: np.ndarray, extent) -> tuple[np.ndarray, np.ndarray]:
    """The warp's normalised coordinates u, v of target points (-1..1 over the circles),
    held within +-:data:`WARP_REACH`: beyond that (where a renderer's grazing rays go, never a
    circle) the surface is level."""
    xm, xh, ym, yh = extent
    return (np.clip((xy[:, 0] - xm) / xh, -WARP_REACH, WARP_REACH),
            np.clip((xy[:, 1] - ym) / yh, -WARP_REACH, WARP_REACH))


def board_basis(model: str, ids, xy: np.ndarray) -> BoardBasis:
    """The shape model ``model`` (``flat``, ``warp`` or ``free``) of circles at ``xy`` (mm)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    ids = tuple(str(i) for i in ids)
    n = len(ids)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    extent = (float(mid[0]), float(half[0]), float(mid[1]), float(half[1]))
    zeros = np.zeros((n, 0))
    if model == "flat":
        return BoardBasis(model, ids, xy, zeros, zeros, zeros, (), extent)
    if model == "warp":
        if np.any(half <= 0):
            raise InputError("a board warp needs circles spread along both board axes")
        u, v = _warp_uv(xy, extent)
        z = np.zeros((n, 2))
        return BoardBasis(model, ids, xy, np.column_stack([1 - u**2, 1 - v**2]),
                          np.column_stack([-2 * u / half[0], z[:, 0]]),
                          np.column_stack([z[:, 0], -2 * v / half[1]]),
                          ("warp_x", "warp_y"), extent)
    if model == "free":
        A = np.column_stack([np.ones(n), xy])
        if n < 4 or np.linalg.matrix_rank(A) < 3:
            raise InputError("per-circle heights need at least 4 circles not on one line")
        # an orthonormal basis of the heights orthogonal to 1, x, y (the gauge)
        Q, _ = np.linalg.qr(A, mode="complete")
        B = Q[:, 3:]
        return BoardBasis(model, ids, xy, B, np.zeros_like(B), np.zeros_like(B),
                          tuple(f"height{k}" for k in range(n - 3)), extent)
    raise InputError(f"unknown board model {model!r}; expected flat, warp or free")


def heights_determined(basis: BoardBasis) -> bool:
    """Whether the circles' heights tell every parameter of a shape model apart from the
    plane's own tilt and offset (``1, x, y``, which the pose absorbs): ``[1, x, y, H]`` of
    full column rank. The warp of a target whose circles all sit on its corners and edges
    (cumcm2008's, where ``1 - v^2`` vanishes at every circle) is not: its fit is degenerate.

    >>> import numpy as np
    >>> corners = np.array([[-50, 50], [-20, 50], [50, 50], [50, -50], [-50, -50]], float)
    >>> heights_determined(board_basis("warp", "ABCDE", corners))
    False
    >>> grid = np.array([[x, y] for y in range(0, 60, 20) for x in range(0, 80, 20)], float)
    >>> heights_determined(board_basis("warp", range(12), grid))
    True
    """
    n, p = basis.height.shape
    if p == 0:
        return True
    A = np.column_stack([np.ones(n), basis.xy, basis.height])
    return bool(np.linalg.matrix_rank(A, tol=1e-9 * max(1.0, float(np.abs(A).max()))) == 3 + p)


@dataclass(frozen=True)
class BoardShape:
    """The estimated shape of the board.

    Attributes
    ----------
    basis : the :class:`BoardBasis`
    parameters : (P,) estimate (mm for warp's c_x, c_y)
    covariance : (P, P) its covariance, mm^2
    """

    basis: BoardBasis
    parameters: np.ndarray
    covariance: np.ndarray

    @property
    def model(self) -> str:
        return self.basis.model

    @property
    def heights_mm(self) -> np.ndarray:
        """(N,) each circle's height off the nominal plane, mm."""
        return self.basis.heights(self.parameters)

    @property
    def heights_std_mm(self) -> np.ndarray:
        """(N,) 1-sigma of each height, mm."""
        B = self.basis.height
        if not self.basis.size:
            return np.zeros(len(self.basis.ids))
        return np.sqrt(np.clip(np.einsum("ij,jk,ik->i", B, self.covariance, B), 0, None))

    def peak_to_valley(self) -> tuple[float, float]:
        """Highest minus lowest circle height (mm) and its first-order 1-sigma (the
        difference of the two extreme circles' heights, with their covariance)."""
        if not self.basis.size:
            return 0.0, 0.0
        z = self.heights_mm
        hi, lo = int(np.argmax(z)), int(np.argmin(z))
        g = self.basis.height[hi] - self.basis.height[lo]
        return float(z[hi] - z[lo]), float(np.sqrt(max(g @ self.covariance @ g, 0.0)))

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """The board's height (mm) at any target-plane points ``xy`` ((K, 2) mm): the warp's
        paraboloid everywhere, or for per-circle heights the height of the nearest circle
        (each circle a flat disc). This is the surface a renderer draws."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        if self.model == "flat" or not self.basis.size:
            return np.zeros(len(xy))
        if self.model == "warp":
            u, v = _warp_uv(xy, self.basis.extent)
            return self.parameters[0] * (1 - u**2) + self.parameters[1] * (1 - v**2)
        from scipy.spatial import cKDTree

        _, idx = cKDTree(self.basis.xy).query(xy)
        return self.heights_mm[idx]

    def summary(self) -> str:
        """One line: the model, its peak-to-valley with sigma, and the warp's parameters."""
        ptv, sd = self.peak_to_valley()
        text = f"{self.model}, peak-to-valley {ptv:.4f} +- {sd:.4f} mm over the circles"
        if self.model == "warp":
            std = np.sqrt(np.clip(np.diag(self.covariance), 0, None))
            text += "; " + ", ".join(f"{n} = {v:+.4f} +- {e:.4f} mm" for n, v, e in
                                     zip(self.basis.names, self.parameters, std))
        elif self.model == "free":
            z, zs = self.heights_mm, self.heights_std_mm
            text += (f"; {len(z)} circle heights off their best plane, RMS "
                     f"{float(np.sqrt(np.mean(z**2))):.4f} mm (typical sigma "
                     f"{float(np.median(zs)):.4f} mm)")
        return text

    def on_surface(self, points: np.ndarray) -> np.ndarray:
        """Target points (N, 3) mm moved up by the surface's height under them
        (:meth:`height_at`): a circle's boundary or centre as a renderer draws it."""
        out = np.array(points, float).reshape(-1, 3)
        out[:, 2] += self.height_at(out[:, :2])
        return out

    def lift(self, ids, object_points: np.ndarray) -> np.ndarray:
        """Target points (N, 3) mm of the circles ``ids`` moved to their estimated heights."""
        out = np.array(object_points, float)
        out[:, 2] += self.heights_mm[circle_index(self.basis, ids)]
        return out

    def normals_of(self, ids) -> np.ndarray:
        """(N, 3) the board's normals under the circles ``ids`` (target frame)."""
        return self.basis.normals(self.parameters, circle_index(self.basis, ids))

    def to_document(self) -> dict:
        ptv, ptv_std = self.peak_to_valley()
        doc = {"model": self.model, "parameters": dict(zip(self.basis.names,
                                                           self.parameters.tolist())),
               "parameter_std": dict(zip(self.basis.names, np.sqrt(np.clip(
                   np.diag(self.covariance), 0, None)).tolist())),
               "peak_to_valley_mm": ptv, "peak_to_valley_std_mm": ptv_std,
               "extent_mm": {"x_mid": self.basis.extent[0], "x_half": self.basis.extent[1],
                             "y_mid": self.basis.extent[2], "y_half": self.basis.extent[3]},
               "circles": [{"id": i, "xy_mm": list(map(float, p)), "height_mm": float(z),
                            "height_std_mm": float(s)}
                           for i, p, z, s in zip(self.basis.ids, self.basis.xy,
                                                 self.heights_mm, self.heights_std_mm)]}
        if self.model == "warp":
            doc["formula"] = ("z = warp_x (1 - u^2) + warp_y (1 - v^2), u = (x - x_mid) / "
                              "x_half, v = (y - y_mid) / y_half")
        return doc

    @classmethod
    def from_document(cls, doc: dict) -> BoardShape:
        """The shape from its document, with the covariance of its standard deviations (the
        correlations are in CAMERA.json's full covariance, which its reader puts back)."""
        try:
            circles = doc["circles"]
            basis = board_basis(str(doc["model"]), [c["id"] for c in circles],
                                np.array([c["xy_mm"] for c in circles], float))
            p = np.array([float(doc["parameters"][n]) for n in basis.names])
            sd = np.array([float(doc["parameter_std"][n]) for n in basis.names])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"calibration file's board section is malformed ({exc})") from None
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(sd))):
            raise InputError("calibration file's board section holds non-finite numbers")
        return cls(basis, p, np.diag(sd**2))


def circle_index(basis: BoardBasis, ids) -> np.ndarray:
    """Rows of ``basis.ids`` for the circle ids of one view."""
    where = {c: k for k, c in enumerate(basis.ids)}
    missing = [str(i) for i in ids if str(i) not in where]
    if missing:
        raise InputError("the board's shape does not cover circle(s) " + ", ".join(missing[:5])
                         + ": it was estimated from views that never saw them")
    return np.array([where[str(i)] for i in ids], dtype=int)


def basis_for_views(model: str, views) -> BoardBasis:
    """The shape model over every circle any view saw (its nominal x, y from the views)."""
    seen: dict[str, np.ndarray] = {}
    for v in views:
        for i, p in zip(v.ids, v.object_points):
            seen.setdefault(str(i), np.asarray(p[:2], float))
    ids = list(seen)
    return board_basis(model, ids, np.array([seen[i] for i in ids]))

"""The plots of a report, each a pure function returning PNG bytes.

Every image plot has axes in pixels (x right, y down, as the image) and a labelled colour bar
with its unit. matplotlib runs on the Agg backend: no screen is needed.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..calibration.mono import pixel_grid
from ..camera import CameraModel, distort_pixels

DPI = 110


def png(fig) -> bytes:
    """Render a figure to PNG bytes and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _image_axes(ax, width: int, height: int, title: str) -> None:
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [px]")
    ax.set_ylabel("y [px]")
    ax.set_title(title)


def study_plot(study) -> bytes:
    """A study's curves against its x column."""
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    x = study.column(study.x)
    floor = 1e-4
    for col in study.ys:
        y = study.column(col)
        if np.isfinite(y).any():
            if study.logy:
                y = np.where(np.isfinite(y), np.maximum(y, floor), np.nan)
            ax.plot(x, y, marker="o", ms=3, label=col)
    if study.logy:
        ax.set_yscale("log")
        ax.text(0.99, 0.01, f"values below {floor:g} drawn at {floor:g}", fontsize=6,
                ha="right", va="bottom", transform=ax.transAxes)
    ax.set_xlabel(study.x)
    ax.set_ylabel(study.ylabel)
    ax.set_title(study.title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return png(fig)


def residual_vectors(width: int, height: int, points: list[np.ndarray],
                     residuals: list[np.ndarray], title: str = "residual vectors") -> bytes:
    """Every observation's residual as an arrow, magnified; one colour per view."""
    fig, ax = plt.subplots(figsize=(7.5, 7.5 * height / width + 0.6))
    allr = np.vstack(residuals) if residuals else np.zeros((1, 2))
    scale = 0.05 * max(width, height) / max(np.percentile(np.linalg.norm(allr, axis=1), 95),
                                            1e-9)
    cmap = plt.get_cmap("tab20")
    for k, (p, r) in enumerate(zip(points, residuals)):
        ax.quiver(p[:, 0], p[:, 1], r[:, 0], r[:, 1], angles="xy", scale_units="xy",
                  scale=1.0 / scale, color=cmap(k % 20), width=0.002)
    key = 0.05 * max(width, height) / scale
    ax.quiver([0.05 * width], [0.95 * height], [key * scale], [0], angles="xy",
              scale_units="xy", scale=1.0, color="k", width=0.003)
    ax.text(0.05 * width, 0.93 * height, f"{key:.3g} px", fontsize=8)
    _image_axes(ax, width, height, f"{title} (arrows magnified {scale:.0f}x)")
    return png(fig)


def residual_heatmap(width: int, height: int, points: np.ndarray, residuals: np.ndarray,
                     bins: tuple[int, int] = (16, 12)) -> bytes:
    """Mean residual length per image cell."""
    fig, ax = plt.subplots(figsize=(7.5, 7.5 * height / width + 0.6))
    norm = np.linalg.norm(residuals, axis=1)
    ex = np.linspace(-0.5, width - 0.5, bins[0] + 1)
    ey = np.linspace(-0.5, height - 0.5, bins[1] + 1)
    s, _, _ = np.histogram2d(points[:, 0], points[:, 1], [ex, ey], weights=norm)
    n, _, _ = np.histogram2d(points[:, 0], points[:, 1], [ex, ey])
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, s / n, np.nan)
    im = ax.imshow(mean.T, extent=(ex[0], ex[-1], ey[-1], ey[0]), cmap="viridis",
                   interpolation="nearest")
    fig.colorbar(im, ax=ax, label="mean |residual| [px]", shrink=0.8)
    _image_axes(ax, width, height, "residual heat map (empty cells: no observation)")
    return png(fig)


def distortion_field(camera: CameraModel, n: tuple[int, int] = (24, 18)) -> bytes:
    """Where the lens moves each ideal pixel: arrows and the displacement's length."""
    W, H = camera.size
    fig, ax = plt.subplots(figsize=(7.5, 7.5 * H / W + 0.6))
    fine = pixel_grid(W, H, 64, 48, margin=0.0)
    disp = np.linalg.norm(distort_pixels(camera, fine) - fine, axis=1).reshape(48, 64)
    im = ax.imshow(disp, extent=(-0.5, W - 0.5, H - 0.5, -0.5), cmap="magma")
    fig.colorbar(im, ax=ax, label="displacement [px]", shrink=0.8)
    g = pixel_grid(W, H, *n, margin=0.02)
    d = distort_pixels(camera, g) - g
    ax.quiver(g[:, 0], g[:, 1], d[:, 0], d[:, 1], angles="xy", scale_units="xy", scale=1.0,
              color="white", width=0.002)
    _image_axes(ax, W, H, "distortion field (ideal -> distorted pixel, arrows to scale)")
    return png(fig)


def coverage(width: int, height: int, points: list[np.ndarray]) -> bytes:
    """Where the observations fall in the image, one colour per view."""
    fig, ax = plt.subplots(figsize=(7.5, 7.5 * height / width + 0.6))
    cmap = plt.get_cmap("tab20")
    for k, p in enumerate(points):
        ax.plot(p[:, 0], p[:, 1], ".", ms=3, color=cmap(k % 20))
    _image_axes(ax, width, height, f"coverage: {sum(len(p) for p in points)} observations, "
                                   f"{len(points)} views")
    return png(fig)


def uncertainty_map(width: int, height: int, pixels: np.ndarray, std_px: np.ndarray,
                    shape: tuple[int, int]) -> bytes:
    """The projection uncertainty (1 sigma, px) over the image."""
    fig, ax = plt.subplots(figsize=(7.5, 7.5 * height / width + 0.6))
    grid = np.asarray(std_px, float).reshape(shape[1], shape[0])
    px = np.asarray(pixels).reshape(shape[1], shape[0], 2)
    im = ax.contourf(px[..., 0], px[..., 1], grid, levels=14, cmap="viridis")
    fig.colorbar(im, ax=ax, label="projection uncertainty, 1 sigma [px]", shrink=0.8)
    _image_axes(ax, width, height, "projection uncertainty")
    return png(fig)


def board_shape(board: dict) -> bytes:
    """The board's estimated shape (a ``board`` section of CAMERA.json): each circle's height
    off the nominal plane (mm) at its place on the board, with its 1 sigma."""
    xy = np.array([c["xy_mm"] for c in board["circles"]], float).reshape(-1, 2)
    z = np.array([c["height_mm"] for c in board["circles"]], float)
    sd = np.array([c["height_std_mm"] for c in board["circles"]], float)
    fig, ax = plt.subplots(figsize=(7.5, 6.0))
    lim = max(float(np.abs(z).max()), 1e-9)
    sc = ax.scatter(xy[:, 0], xy[:, 1], c=z, cmap="coolwarm", vmin=-lim, vmax=lim, s=160,
                    edgecolors="k", linewidths=0.4)
    for (x, y), h in zip(xy, z):
        ax.annotate(f"{1000 * h:+.0f}", (x, y), ha="center", va="center", fontsize=6)
    fig.colorbar(sc, ax=ax, label="height off the nominal plane [mm] (labels: um)",
                 shrink=0.8)
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_xlabel("board x [mm]")
    ax.set_ylabel("board y [mm]")
    ax.set_title(f"board shape ({board['model']}): peak-to-valley "
                 f"{board['peak_to_valley_mm']:.4f} +- {board['peak_to_valley_std_mm']:.4f} mm; "
                 f"typical height sigma {float(np.median(sd)):.4f} mm", fontsize=9)
    return png(fig)


def epipolar_errors(errors: list[np.ndarray]) -> bytes:
    """Histogram of the centres' distances to their epipolar lines."""
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    e = np.concatenate(errors) if errors else np.zeros(1)
    ax.hist(e, bins=40, color="tab:blue")
    ax.set_xlabel("distance of the right centre to its epipolar line [px]")
    ax.set_ylabel("centres")
    ax.set_title(f"epipolar error: RMS {np.sqrt(np.mean(e**2)):.4f} px, max {e.max():.4f} px")
    return png(fig)


def image_pair(left: np.ndarray, right: np.ndarray, title: str, lines: int = 12) -> bytes:
    """Two images side by side with horizontal lines (for a rectified pair)."""
    H, W = left.shape[:2]
    fig, axes = plt.subplots(1, 2, figsize=(11, 11 * H / (2 * W) + 0.8))
    for ax, img, name in zip(axes, (left, right), ("left", "right")):
        ax.imshow(img, cmap="gray" if img.ndim == 2 else None)
        for y in np.linspace(0, H - 1, lines):
            ax.axhline(y, color="lime", lw=0.6)
        _image_axes(ax, W, H, name)
    fig.suptitle(title)
    return png(fig)


def image(img: np.ndarray, title: str) -> bytes:
    """A grey image with pixel axes."""
    H, W = img.shape[:2]
    fig, ax = plt.subplots(figsize=(7.5, 7.5 * H / W + 0.6))
    ax.imshow(img, cmap="gray", vmin=0, vmax=255)
    _image_axes(ax, W, H, title)
    return png(fig)


def rig_top_view(positions: np.ndarray, axes: np.ndarray, names: list[str],
                 boards: np.ndarray, normals: np.ndarray, links: list[tuple[int, int, int]]
                 ) -> bytes:
    """The rig seen from above (the reference frame's x to the right, z up the page): each
    camera's optical centre and axis, the board placements with their normals, and a line
    per pair of cameras that share moments (its width grows with their number).

    Parameters
    ----------
    positions, axes : (N, 3) optical centres (mm) and unit optical axes, reference frame
    boards, normals : (M, 3) board centres (mm) and unit normals
    links : (i, j, shared moments)
    """
    fig, ax = plt.subplots(figsize=(6.5, 6.0))
    scale = 0.15 * max(float(np.ptp(np.r_[positions[:, [0, 2]], boards[:, [0, 2]]])), 1.0)
    top = max(k for _, _, k in links) if links else 1
    for i, j, k in links:
        ax.plot(positions[[i, j], 0], positions[[i, j], 2], color="0.7",
                lw=0.5 + 3.0 * k / top, zorder=1)
    ax.scatter(boards[:, 0], boards[:, 2], s=12, color="tab:green",
               label="board placements (origin, normal)", zorder=2)
    ax.quiver(boards[:, 0], boards[:, 2], normals[:, 0], normals[:, 2], color="tab:green",
              scale_units="xy", scale=1.0 / (0.5 * scale), width=0.003, zorder=2)
    ax.scatter(positions[:, 0], positions[:, 2], s=40, color="tab:blue", label="cameras",
               zorder=3)
    ax.quiver(positions[:, 0], positions[:, 2], axes[:, 0], axes[:, 2], color="tab:blue",
              scale_units="xy", scale=1.0 / scale, width=0.004, zorder=3)
    for name, p in zip(names, positions):
        ax.annotate(name, (p[0], p[2]), textcoords="offset points", xytext=(5, 5))
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm] (reference camera frame)")
    ax.set_ylabel("z [mm]")
    ax.set_title("top view: cameras, optical axes, board placements; grey: shared moments")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return png(fig)

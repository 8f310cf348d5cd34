"""Review pictures of a predicted paint film, written as PNG files (atomically).

matplotlib is imported inside the functions (Agg canvas, no pyplot state), so importing this module costs
nothing. `film_rgba` is the one film colour map, shared with the rerun recording: blue where the film is
thin, green within tolerance, red where thick. Tolerances are relative: a film t is within tolerance when
|t / target - 1| <= tolerance.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opl.io.atomic import atomic_path
from opl.errors import ConfigError, GeometryError

# Colour stops (RGB 0..255) of the film map, by film / target.
_THIN_0 = np.array([25.0, 45.0, 150.0])  # bare
_THIN_1 = np.array([125.0, 185.0, 245.0])  # just under the band
_OK_0 = np.array([30.0, 140.0, 60.0])  # lower edge of the band
_OK_1 = np.array([150.0, 210.0, 60.0])  # upper edge of the band
_THICK_0 = np.array([250.0, 160.0, 50.0])  # just over the band
_THICK_1 = np.array([165.0, 0.0, 0.0])  # twice the target and above

VIEWS = {
    "iso": (30.0, -60.0),
    "iso_back": (30.0, 120.0),
    "front": (0.0, -90.0),
    "back": (0.0, 90.0),
    "left": (0.0, 180.0),
    "right": (0.0, 0.0),
    "top": (90.0, -90.0),
    "bottom": (-90.0, -90.0),
}
"""Named viewpoints, (elevation, azimuth) in degrees as matplotlib's 3D axes use them (z up)."""


#: The film picture: pixels on a panel's long side, and the supersampling factor (antialiasing).
RENDER_PX = 640
RENDER_SUPERSAMPLE = 1


def _check_target(target_mm: float, tolerance: float) -> None:
    if not (np.isfinite(target_mm) and target_mm > 0):
        raise ConfigError(f"target_mm = {target_mm!r} must be > 0")
    if not (np.isfinite(tolerance) and 0 < tolerance < 1):
        raise ConfigError(f"tolerance = {tolerance!r} must be in (0, 1)")


#: The film colour map's three linear ramps, over film / target: thin [0, lo), within [lo, hi], thick
#: (hi, 2] and on (lo, hi = 1 -+ tolerance): colours at the ramp's two ends.
_RAMP_COLORS = (np.stack([_THIN_0, _OK_0, _THICK_0]), np.stack([_THIN_1, _OK_1, _THICK_1]))


def _ramps(tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """(start (3,), width (3,)) of the thin, within and thick ramps over film / target."""
    lo, hi = 1.0 - tolerance, 1.0 + tolerance
    return np.array([0.0, lo, hi]), np.array([lo, hi - lo, 2.0 - hi])


def _ramp_position(r: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """(ramp index (...,) 0 thin / 1 within / 2 thick, position u in [0, 1] along it) of film / target r."""
    start, width = _ramps(tolerance)
    ramp = (r >= start[1]).astype(np.intp) + (r > start[2])
    return ramp, np.clip((r - start[ramp]) / width[ramp], 0.0, 1.0)


def _ramp_rgba(ramp: np.ndarray, u: np.ndarray) -> np.ndarray:
    c0, c1 = _RAMP_COLORS
    rgba = np.empty(np.shape(u) + (4,), dtype=np.uint8)
    rgba[..., :3] = np.round(c0[ramp] + u[..., None] * (c1 - c0)[ramp])
    rgba[..., 3] = 255
    return rgba


def film_rgba(thickness_mm, target_mm: float, tolerance: float) -> np.ndarray:
    """(...,) film thickness mm -> (..., 4) uint8 RGBA: blue thin, green within tolerance, red thick."""
    _check_target(target_mm, tolerance)
    return _ramp_rgba(*_ramp_position(np.asarray(thickness_mm, dtype=float) / target_mm, tolerance))


#: `FilmColors` looks the position along each ramp up on this many steps (a colour at most one level of
#: 255 off `film_rgba`'s).
FILM_COLOR_STEPS = 4096


class FilmColors:
    """`film_rgba` packed as rerun's uint32 0xRRGGBBAA, by table look-up: for the many film frames of a
    recording (faster than computing each colour; the colours are within one table step)."""

    def __init__(self, target_mm: float, tolerance: float, steps: int = FILM_COLOR_STEPS) -> None:
        _check_target(target_mm, tolerance)
        self.target_mm, self.tolerance, self.steps = target_mm, tolerance, steps
        u = np.arange(steps + 1) / steps
        c = _ramp_rgba(np.repeat(np.arange(3), steps + 1), np.tile(u, 3)).astype(np.uint32)
        self.table = (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | c[:, 3]

    def __call__(self, thickness_mm: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        ramp, u = _ramp_position(np.asarray(thickness_mm, dtype=float) / self.target_mm, self.tolerance)
        index = ramp * (self.steps + 1) + (u * self.steps + 0.5).astype(np.intp)
        return np.take(self.table, index, out=out)


def _film_norm(target_mm: float, tolerance: float, vmax: float):
    """A piecewise-linear norm that gives the tolerance band a fifth of the colour bar."""
    from matplotlib.colors import FuncNorm

    x = np.array([0.0, target_mm * (1 - tolerance), target_mm * (1 + tolerance), vmax])
    u = np.array([0.0, 0.4, 0.6, 1.0])
    return FuncNorm((lambda t: np.interp(t, x, u), lambda w: np.interp(w, u, x)), vmin=0.0, vmax=vmax)


def _film_colormap(target_mm: float, tolerance: float, norm):
    """The film map as a matplotlib colormap on the normalised scale of `norm`."""
    from matplotlib.colors import ListedColormap

    samples = norm.inverse(np.linspace(0.0, 1.0, 1024))
    return ListedColormap(film_rgba(samples, target_mm, tolerance) / 255.0, name="opl_film")


def _save(fig, path: str | os.PathLike, dpi: int) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    path = Path(path)
    FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return path


def within_fraction(thickness_mm, area_mm2, target_mm: float, tolerance: float) -> float:
    """Area fraction with |t / target - 1| <= tolerance."""
    t = np.asarray(thickness_mm, dtype=float).reshape(-1)
    a = np.asarray(area_mm2, dtype=float).reshape(-1)
    total = a.sum()
    if total <= 0:
        raise GeometryError("within_fraction: total area is zero")
    return float(a[np.abs(t / target_mm - 1.0) <= tolerance].sum() / total)


def plot_thickness_histogram(
    thickness_mm, area_mm2, target_mm: float, tolerance: float, path: str | os.PathLike, *, bins: int = 60
) -> Path:
    """Area-weighted histogram of film thickness, the tolerance band shaded; PNG at `path`.

    thickness_mm (m,) and area_mm2 (m,): one value and its area per face (or per vertex). The y axis is the
    share of the area in each bin (%); the title gives the area fraction within +-tolerance.
    """
    from matplotlib.figure import Figure

    _check_target(target_mm, tolerance)
    t = np.asarray(thickness_mm, dtype=float).reshape(-1)
    a = np.asarray(area_mm2, dtype=float).reshape(-1)
    if t.shape != a.shape or len(t) == 0:
        raise ConfigError(f"thickness_mm {t.shape} and area_mm2 {a.shape}: want the same non-empty shape")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(a)) and np.all(a >= 0)):
        raise ConfigError("thickness_mm and area_mm2 must be finite, areas >= 0")
    frac = within_fraction(t, a, target_mm, tolerance)
    lo, hi = target_mm * (1 - tolerance), target_mm * (1 + tolerance)
    top = max(2.0 * target_mm, float(np.quantile(t, 0.995)) * 1.05)
    edges = np.linspace(0.0, top, bins + 1)
    share, _ = np.histogram(np.clip(t, 0.0, top), bins=edges, weights=a)
    share = 100.0 * share / a.sum()
    centres = 0.5 * (edges[1:] + edges[:-1])

    fig = Figure(figsize=(7, 4.2))
    ax = fig.add_subplot()
    ax.axvspan(lo, hi, color="#2e8b3c", alpha=0.18, lw=0, label=f"target ±{tolerance:.0%}")
    colours = film_rgba(centres, target_mm, tolerance) / 255.0
    ax.bar(centres, share, width=np.diff(edges), color=colours, edgecolor="#333333", linewidth=0.3)
    ax.axvline(target_mm, color="#1b5e20", lw=1.5, ls="--", label=f"target {target_mm:g} mm")
    mean = float(np.average(t, weights=a)) if a.sum() > 0 else float("nan")
    ax.axvline(mean, color="#333333", lw=1.0, ls=":", label=f"mean {mean:.4g} mm")
    ax.set_xlim(0.0, top)
    ax.set_xlabel("film thickness (mm)")
    ax.set_ylabel("share of area (%)")
    ax.set_title(f"Film thickness: {frac:.1%} of the area within ±{tolerance:.0%} of {target_mm:g} mm")
    ax.legend(loc="upper right", fontsize=8, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(fig, path, dpi=120)


def _view_matrix(elev_deg: float, azim_deg: float) -> np.ndarray:
    """Rows: screen right, screen up, towards the viewer (orthographic, z up like matplotlib)."""
    e, a = np.radians(elev_deg), np.radians(azim_deg)
    towards = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    if abs(np.sin(e)) < 0.999:
        up_hint = np.array([0.0, 0.0, 1.0])
    else:  # looking straight down (up) the z axis: up is where z would have been from a slightly lower view
        up_hint = -np.sign(np.sin(e)) * np.array([np.cos(a), np.sin(a), 0.0])
    right = np.cross(up_hint, towards)
    right /= np.linalg.norm(right)
    up = np.cross(towards, right)
    return np.stack([right, up, towards])


def _views(view) -> list[tuple[str, float, float]]:
    """[(label, elev_deg, azim_deg)] of a view argument: a VIEWS name, an (elev_deg, azim_deg) pair, a
    (label, elev_deg, azim_deg) triple, or a list of up to 4 of those."""
    pair = len(view) == 2 and all(isinstance(x, (int, float, np.number)) for x in view)
    triple = len(view) == 3 and isinstance(view[0], str) and not isinstance(view, str)
    single = isinstance(view, str) or pair or triple
    items = [view] if single else list(view)
    out = []
    for item in items:
        if isinstance(item, str):
            if item not in VIEWS:
                raise ConfigError(f"view {item!r}: want one of {', '.join(VIEWS)} or (elev_deg, azim_deg)")
            out.append((item, *VIEWS[item]))
        elif len(item) == 3 and isinstance(item[0], str):
            out.append((item[0], float(item[1]), float(item[2])))
        else:
            elev, azim = (float(x) for x in item)
            out.append((f"elev {elev:g}°, azim {azim:g}°", elev, azim))
    if not 1 <= len(out) <= 4:
        raise ConfigError(f"view: want 1 to 4 viewpoints, got {len(out)}")
    return out


@dataclass(frozen=True)
class FilmViews:
    """The film picture's panels, rendered (`film_views`): per panel its label, RGB image (h, w, 3) in
    [0, 1] and extent (x0, x1, y0, y1) mm; and the area fraction within tolerance (for the title)."""

    panels: tuple[tuple[str, np.ndarray, tuple[float, float, float, float]], ...]
    within_fraction: float


def film_views(vertices, faces, face_thickness_mm, target_mm: float, tolerance: float, view=("iso", "iso_back"),
               *, resolution_px: int = RENDER_PX) -> FilmViews:
    """The panels of `plot_part_film`, rendered (numpy only: no matplotlib)."""
    from opl.review.render import downsample, rasterize

    _check_target(target_mm, tolerance)
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    th = np.asarray(face_thickness_mm, dtype=float).reshape(-1)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise GeometryError(f"vertices {v.shape}, faces {f.shape}: want (n, 3) and (f, 3), f > 0")
    if th.shape != (len(f),):
        raise ConfigError(f"face_thickness_mm shape {th.shape}: want ({len(f)},), one per face")
    if f.min() < 0 or f.max() >= len(v):
        raise GeometryError(f"faces index vertices {f.min()}..{f.max()}: want 0..{len(v) - 1}")
    if not (isinstance(resolution_px, int) and 16 <= resolution_px <= 4096):
        raise ConfigError(f"resolution_px = {resolution_px!r}: want an int in 16..4096")
    tri = v[f]  # (f, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    frac = within_fraction(th, area, target_mm, tolerance) if area.sum() > 0 else float("nan")
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nn = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, nn, out=np.zeros_like(normals), where=nn > 0)
    base = film_rgba(th, target_mm, tolerance)[:, :3] / 255.0
    panels = []
    for label, elev, azim in _views(view):
        m = _view_matrix(elev, azim)
        p = tri @ m.T  # (f, 3, 3): screen x, y, depth (towards the viewer)
        shade = 0.45 + 0.55 * np.abs(normals @ m[2])  # two-sided Lambert, light from the viewer
        colours = np.clip(base * shade[:, None], 0.0, 1.0)
        lo, hi = p[:, :, :2].reshape(-1, 2).min(axis=0), p[:, :, :2].reshape(-1, 2).max(axis=0)
        pad = 0.03 * float(max(hi - lo))
        lo, hi = lo - pad, hi + pad
        size = RENDER_SUPERSAMPLE * resolution_px / float(max(hi - lo))  # pixels per mm
        w_px, h_px = (max(1, int(round(float(e) * size))) for e in (hi - lo))
        xy = np.stack([(p[:, :, 0] - lo[0]) * size, (hi[1] - p[:, :, 1]) * size], axis=-1)
        image = downsample(rasterize(xy, p[:, :, 2], colours, w_px, h_px), RENDER_SUPERSAMPLE)
        panels.append((label, image, (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))))
    return FilmViews(tuple(panels), float(frac))


def plot_part_film(
    vertices,
    faces,
    face_thickness_mm,
    target_mm: float,
    tolerance: float,
    path: str | os.PathLike,
    view=("iso", "iso_back"),
    *,
    resolution_px: int = RENDER_PX,
    title: str | None = None,
    views: FilmViews | None = None,
) -> Path:
    """A picture of the part coloured by film thickness, with a colour bar; PNG at `path`.

    vertices (n, 3) mm, faces (f, 3) int, face_thickness_mm (f,). view: a name from VIEWS, an
    (elev_deg, azim_deg) pair, a (label, elev_deg, azim_deg) triple, or a list of up to 4 of them (one
    panel each). Orthographic projection,
    every face drawn by the z-buffered renderer `opl.review.render` (the nearest face at each pixel, whatever the
    mesh size) at RENDER_SUPERSAMPLE x resolution_px on the panel's long side and box-filtered down, each
    face shaded by its angle to the viewer. views: the panels already rendered by `film_views` with
    these arguments (then only the figure is drawn here).
    """
    from matplotlib.cm import ScalarMappable
    from matplotlib.figure import Figure

    if views is None:
        views = film_views(vertices, faces, face_thickness_mm, target_mm, tolerance, view,
                           resolution_px=resolution_px)
    vmax = 2.0 * target_mm
    width = 5.2 * len(views.panels) + 1.0
    fig = Figure(figsize=(width, 5.0))
    gs = fig.add_gridspec(1, len(views.panels) + 1, width_ratios=[1.0] * len(views.panels) + [0.05])
    for i, (label, image, (x0, x1, y0, y1)) in enumerate(views.panels):
        ax = fig.add_subplot(gs[0, i])
        ax.imshow(image, extent=(x0, x1, y0, y1), interpolation="antialiased", origin="upper")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.set_title(label, fontsize=10)
    cax = fig.add_subplot(gs[0, -1])
    norm = _film_norm(target_mm, tolerance, vmax)
    mappable = ScalarMappable(norm=norm, cmap=_film_colormap(target_mm, tolerance, norm))
    bar = fig.colorbar(mappable, cax=cax, extend="max")
    ticks = [0.0, target_mm * (1 - tolerance), target_mm, target_mm * (1 + tolerance), vmax]
    bar.set_ticks(ticks)
    bar.set_ticklabels([f"{x:.3g}" for x in ticks])
    bar.set_label("film thickness (mm)")
    default = (f"Predicted film: target {target_mm:g} mm ±{tolerance:.0%} "
               f"({views.within_fraction:.1%} of the area within)")
    fig.suptitle(title or default)
    fig.subplots_adjust(left=0.02, right=0.93, bottom=0.04, top=0.88, wspace=0.05)
    return _save(fig, path, dpi=110)

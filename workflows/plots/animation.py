"""Displacement-coloured pictures of a moving pile: animations (mp4, GIF) and the failing step.

Contract: a ``motion.Clip`` (or a ``motion.FailingStep``) in, files or a Figure out. Every
mobile element is a circle of radius r_g coloured by its distance from the clip's reference pile
in units of r_g (one colour scale for the whole clip: 0 to the largest displacement of any frame,
so colours compare across frames), with a colour bar; grains are joined by their bonds
(``pictures.grain_bond_segments``), walls are grey circles, gravity's direction is an arrow.
Collections are labelled as in ``pictures``: "elements", "walls", "grain bonds".

``write_animation`` picks the writer from the suffix: ``.mp4`` with ffmpeg (matplotlib's
FFMpegWriter, H.264; ffmpeg comes from the system, ``.ci/run`` installs Debian's), ``.gif`` with
pillow (PillowWriter). One ``grab_frame`` per clip frame, so the file has exactly
``clip.n_frames`` frames.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

import engine

from .. import outputs
from .figures import PlotError
from .motion import Clip, FailingStep
from .pictures import WALL_COLOR, _finish, grain_bond_segments

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

ANIMATION_FORMATS = (".mp4", ".gif")
CMAP = "viridis"
WIDTH_INCHES = 7.0


def draw_moving(ax: Axes, pos: NDArray[np.float64], walls: NDArray[np.float64],
                grain_start: NDArray[np.int64], radius: float, displacement: NDArray[np.float64],
                vmax: float) -> tuple[Any, Any]:
    """Draw mobile elements coloured by ``displacement`` [r_g], their bonds and the walls.

    Args:
        ax: the axes.
        pos: (n_mobile, 2) element centres [length].
        walls: (n_wall, 2) wall element centres [length].
        grain_start: (n_grain + 1,) CSR offsets of the grains' elements.
        radius: r_g [length].
        displacement: (n_mobile,) colour values [r_g].
        vmax: top of the colour scale [r_g].

    Returns:
        The elements' EllipseCollection and the bonds' LineCollection (a frame update sets
        their offsets, array and segments).
    """
    from matplotlib.collections import EllipseCollection, LineCollection

    n = pos.shape[0]
    d = np.full(n, 2.0 * radius)
    if walls.shape[0]:
        dw = np.full(walls.shape[0], 2.0 * radius)
        ax.add_collection(EllipseCollection(dw, dw, np.zeros_like(dw), units="xy",
                                            offsets=walls, offset_transform=ax.transData,
                                            facecolors=WALL_COLOR, edgecolors="0.4",
                                            linewidths=0.3, label="walls", zorder=1))
    elements = EllipseCollection(d, d, np.zeros(n), units="xy", offsets=pos,
                                 offset_transform=ax.transData, cmap=CMAP, edgecolors="0.15",
                                 linewidths=0.3, label="elements", zorder=2)
    elements.set_array(np.asarray(displacement, dtype=np.float64))
    elements.set_clim(0.0, vmax)
    ax.add_collection(elements)
    bonds = LineCollection(cast(Any, grain_bond_segments(pos, grain_start)), colors="k",
                           linewidths=1.2, label="grain bonds", zorder=3)
    ax.add_collection(bonds)
    return elements, bonds


def _proxies() -> list[Any]:
    """Legend entries of the grain bonds and the walls (collections have no legend handles)."""
    from matplotlib.lines import Line2D

    return [Line2D([], [], color="k", lw=1.2, label="grain bonds"),
            Line2D([], [], ls="none", marker="o", markersize=7, markerfacecolor=WALL_COLOR,
                   markeredgecolor="0.4", label="wall elements")]


def _colorbar(fig: Figure, elements: Any, ax: Axes, reference_text: str,
              threshold: float | None = None) -> Any:
    cb = fig.colorbar(elements, ax=ax, shrink=0.85, pad=0.02)
    cb.set_label(f"displacement |Δr| [r_g]\nfrom {reference_text}", fontsize=9)
    if threshold is not None and threshold <= elements.get_clim()[1]:
        cb.ax.axhline(threshold, color="white", lw=1.5)
        cb.ax.axhline(threshold, color="k", lw=0.8, ls="--")
        cb.ax.text(-0.15, threshold, "d*", transform=cb.ax.get_yaxis_transform(),
                   ha="right", va="center", fontsize=8)
    return cb


def _gravity_arrow(ax: Axes, angle: float, top: float) -> None:
    """An arrow along g = (sin θ, −cos θ) at the top left, above ``top`` (the highest mobile
    element [length]; the y range grows to make room); data units, so that equal aspect keeps
    its direction. None for θ = 0 (gravity down the page, as usual)."""
    if angle == 0.0:
        return
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    size = 0.07 * (x1 - x0)
    cy = top + 1.3 * size
    if y1 < cy + 0.3 * size:
        y1 = cy + 0.3 * size
        ax.set_ylim(y0, y1)
    cx = x0 + 0.12 * (x1 - x0)
    tip = (cx + size * math.sin(angle), cy - size * math.cos(angle))
    ax.annotate("", xy=tip, xytext=(cx, cy),
                arrowprops={"arrowstyle": "-|>", "color": "tab:red", "lw": 1.5})
    ax.text(cx - 0.25 * size, cy, "g", color="tab:red", ha="right", va="center", fontsize=10)


def _fit_height(fig: Figure, ax: Axes, dpi: float) -> None:
    """Size the figure to the axes' extent (equal aspect): a first height from the data's
    aspect, then less by the empty band the layout leaves around the equal-aspect box; an even
    number of pixels wide and high (H.264 in yuv420p wants even sides)."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    h = float(np.clip(WIDTH_INCHES * 0.8 * (y1 - y0) / max(x1 - x0, 1e-12) + 1.1, 2.6, 8.0))
    fig.set_size_inches(WIDTH_INCHES, h)
    fig.draw_without_rendering()
    slack = (ax.get_position(original=True).height - ax.get_position().height) * h
    h = max(2.6, h - max(0.0, slack))
    def even(v: float) -> float:
        return 2 * round(v * dpi / 2) / dpi

    fig.set_size_inches(even(WIDTH_INCHES), even(h))


def clip_figure(clip: Clip, dpi: float = 100.0) -> tuple[Figure, Any, Any, Any]:
    """The figure of frame 0 of ``clip``: (figure, elements, bonds, stamp text)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH_INCHES, 5.0), dpi=dpi, layout="constrained")
    ax = fig.add_subplot()
    disp = clip.displacement()
    vmax = float(disp.max()) if disp.size and disp.max() > 0 else 1.0
    elements, bonds = draw_moving(ax, clip.pos[0], clip.walls, clip.grain_start, clip.radius,
                                  disp[0], vmax)
    every = np.concatenate([clip.pos.reshape(-1, 2), clip.walls])
    n_all = clip.pos.shape[0] * clip.pos.shape[1]
    _finish(ax, every, n_all, clip.radius)
    _gravity_arrow(ax, clip.gravity_angle, float(clip.pos[..., 1].max()) + clip.radius)
    _colorbar(fig, elements, ax, clip.reference_text)
    fig.suptitle(clip.title, fontsize=10)
    stamp = ax.set_title(clip.stamps[0], loc="right", fontsize=9)
    _fit_height(fig, ax, dpi)
    return fig, elements, bonds, stamp


def writer_for(path: Path, fps: float) -> Any:
    """The matplotlib writer of ``path``'s suffix (PlotError for another suffix, a bad fps, or
    mp4 without ffmpeg)."""
    from matplotlib import animation

    suffix = path.suffix.lower()
    if suffix not in ANIMATION_FORMATS:
        raise PlotError(f"-o {path}: allowed extensions: {', '.join(ANIMATION_FORMATS)} "
                        "(mp4 with ffmpeg, gif with pillow)")
    if not (math.isfinite(fps) and fps > 0):
        raise PlotError(f"--fps {fps!r}; allowed: a positive number of frames per second")
    if suffix == ".gif":
        return _marked_gif()(fps=cast(Any, fps))  # typed int, any number works
    if not animation.FFMpegWriter.isAvailable():
        raise PlotError(f"-o {path}: mp4 needs ffmpeg, which is not on PATH; install it "
                        "(Debian: apt-get install ffmpeg) or write a .gif")
    # written under a temporary name (outputs): the container is named, not guessed from it;
    # the comment marks the movie as ours
    return animation.FFMpegWriter(fps=cast(Any, fps), codec="h264",
                                  extra_args=["-pix_fmt", "yuv420p", "-f", "mp4"],
                                  metadata={"comment": outputs.MOVIE_MARK})


@functools.cache
def _marked_gif() -> type:
    """matplotlib's GIF writer marked as ours (a class made on first use: matplotlib is
    imported when a command draws)."""
    from matplotlib import animation

    class MarkedGif(animation.PillowWriter):
        """matplotlib's GIF writer, with the comment that marks the movie as ours and the
        format named (the file is written under a temporary name, ``outputs``)."""

        def finish(self) -> None:
            frames = self._frames  # type: ignore[attr-defined]  # set by PillowWriter.setup
            frames[0].save(self.outfile, format="GIF", save_all=True, append_images=frames[1:],
                           duration=int(1000 / self.fps), loop=0,
                           comment=outputs.MOVIE_MARK.encode())

    return MarkedGif



def write_animation(clip: Clip, path: str | Path | outputs.Target, fps: float = 10.0,
                    dpi: float = 100.0) -> Path:
    """Write ``clip`` as an mp4 or GIF (by the suffix), one file frame per clip frame, through
    the guarded writer (``outputs``: marked as ours, written whole or not at all).

    Raises:
        PlotError: another suffix, a bad fps, or mp4 without ffmpeg.
        OutputRefused: a file there that is not a repose movie (without ``--force``).
    """
    target = outputs.as_target(path, "movie")
    writer = writer_for(target.path, fps)
    fig, elements, bonds, stamp = clip_figure(clip, dpi)
    disp = clip.displacement()

    def produce(tmp: Path) -> None:
        with writer.saving(fig, str(tmp), dpi):
            for k in range(clip.n_frames):
                elements.set_offsets(clip.pos[k])
                elements.set_array(disp[k])
                bonds.set_segments(cast(Any, grain_bond_segments(clip.pos[k],
                                                                 clip.grain_start)))
                stamp.set_text(clip.stamps[k])
                writer.grab_frame()

    return target.write(produce)


def avalanche_figure(fail: FailingStep, radius: float, case: str, dpi: float = 150.0) -> Figure:
    """The pile at Θs coloured by how far each element moved in the failing step.

    Elements are drawn where the step left them (``fail.after``), coloured by
    ``|r_after − r_before| / r_g``; the dashed line is the free surface before the step (highest
    element centre per column 2 r_g wide), the colour bar marks the detector's threshold d*.

    Args:
        fail: the failing step (``motion.failing_step``).
        radius: r_g [length].
        case: the case, for the title.
        dpi: resolution the figure's size is rounded for.
    """
    from matplotlib.figure import Figure

    before, after = fail.before, fail.after
    nm = after.n_mobile
    disp = np.linalg.norm(after.pos[:nm] - before.pos[:nm], axis=1) / radius
    fig = Figure(figsize=(WIDTH_INCHES, 5.0), dpi=dpi, layout="constrained")
    ax = fig.add_subplot()
    vmax = float(disp.max()) if disp.size and disp.max() > 0 else 1.0
    elements, _ = draw_moving(ax, after.pos[:nm], after.pos[nm:], after.grain_start, radius,
                              disp, vmax)
    # mobile rows of both piles first (_finish cuts y above the highest mobile element)
    _finish(ax, np.concatenate([after.pos[:nm], before.pos[:nm], after.pos[nm:]]), 2 * nm,
            radius)
    x_lo, x_hi = ax.get_xlim()
    px, ph = engine.surface_profile(before, radius, x_lo, x_hi)
    (surface,) = ax.plot(px, ph + radius, color="tab:red", ls="--", lw=1.0,
                         label="surface before the step", zorder=4)
    _gravity_arrow(ax, after.gravity_angle, float(max(after.pos[:nm, 1].max(),
                                                      before.pos[:nm, 1].max())) + radius)
    _colorbar(fig, elements, ax, "the last held pile", fail.threshold)
    r = fail.result
    moved = int(np.sum(disp > fail.threshold))
    fig.suptitle(f"{case}: the step that fired, Θstable = {r.theta_stable:.4g}° → "
                 f"Θs = {r.theta_s:.4g}°", fontsize=10)
    ax.set_title(f"{moved} of {nm} elements moved more than d* = {fail.threshold:g} r_g "
                 f"(max {disp.max():.3g} r_g)", fontsize=9)
    fig.legend(handles=[surface, *_proxies()], loc="outside lower center", ncols=3,
               fontsize=8, frameon=False)
    _fit_height(fig, ax, dpi)
    return fig


def trajectories_figure(clips: list[Clip], dpi: float = 150.0) -> Figure:
    """The paper's Fig. 3: a collapse at consecutive time intervals, one panel per clip
    (``motion.collapse_window``): every element where the interval ends, coloured by how far
    it moved over the interval [r_g] (one scale for all panels), and its trajectory over the
    interval as a heavier line.

    Args:
        clips: the intervals, each a Clip whose reference is the pile at its start.
        dpi: resolution the figure's size is rounded for.
    """
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    if not clips:
        raise PlotError("trajectories: no interval given; allowed: one or more --at")
    fig = Figure(figsize=(4.0 * len(clips) + 1.4, 4.8), dpi=dpi, layout="constrained")
    axes = fig.subplots(1, len(clips), squeeze=False)[0]
    vmax = max(float(c.displacement()[-1].max()) for c in clips) or 1.0
    elements = None
    for ax, clip in zip(axes, clips, strict=True):
        last = clip.pos[-1]
        elements, _ = draw_moving(ax, last, clip.walls, clip.grain_start, clip.radius,
                                  clip.displacement()[-1], vmax)
        paths = np.swapaxes(clip.pos, 0, 1)  # (element, frame, xy)
        moved = clip.displacement()[-1] > 0.05
        ax.add_collection(LineCollection(list(paths[moved]), colors="tab:red", linewidths=1.6,
                                         zorder=4, label="trajectories"))
        every = np.concatenate([clip.pos.reshape(-1, 2), clip.walls])
        _finish(ax, every, clip.pos.shape[0] * clip.pos.shape[1], clip.radius)
        hi = float(clip.pos[..., 1].max()) + 2 * clip.radius
        ax.set_ylim(ax.get_ylim()[0], hi)
        xs = clip.pos[..., 0][:, clip.pos[..., 1].max(axis=0) > -1]
        ax.set_xlim(-clip.radius, max(float(xs.max()) + 4 * clip.radius, 0.0))
        ax.set_title(f"{clip.stamps[0]} to {clip.stamps[-1].removeprefix('t = ')}",
                     loc="left", fontsize=9)
    assert elements is not None
    cb = fig.colorbar(elements, ax=list(axes), shrink=0.85, pad=0.02)
    cb.set_label("displacement |Δr| over the interval [r_g]", fontsize=9)
    fig.suptitle(f"{clips[0].title}\ntrajectories over each interval (red lines), colour: "
                 "how far each element moved in it", fontsize=9)
    return fig

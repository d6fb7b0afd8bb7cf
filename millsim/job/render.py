"""Offscreen pictures of a run: workpiece frames (pyvista / VTK) and the growth plot (matplotlib).

This is the only millsim module that imports pyvista. It renders with `pv.OFF_SCREEN = True` and an
offscreen `pv.Plotter`, so no display is needed (VTK picks EGL or OSMesa when there is no X server).
`growth.png` is drawn by matplotlib's Agg canvas directly (no pyplot, no global backend switch).

Every image is written to a temporary name in the target folder and renamed into place, so a
reader never sees half a PNG.

Frames are comparable: the camera depends only on `bounds` (pass the stock's bounds every time),
never on the current mesh, and the projection is parallel (a true isometric view), so the same
point of the stock lands on the same pixel in every frame.
"""
from __future__ import annotations

import os
from typing import Sequence

import numpy as np

__all__ = ["render_frame", "render_growth", "BACKGROUND", "WORKPIECE_COLOR", "TOOL_COLOR"]

BACKGROUND = (1.0, 1.0, 1.0)           # RGB in [0, 1]; tests compare pixels against it
WORKPIECE_COLOR = (0.72, 0.76, 0.80)
TOOL_COLOR = (0.85, 0.45, 0.15)
TEXT_COLOR = (0.1, 0.1, 0.1)
#: Direction from the focal point to the camera: front-right-top, the iso view of CAM programs.
_VIEW_DIRECTION = np.array([1.0, -1.0, 1.0]) / np.sqrt(3.0)
_MARGIN = 1.08                         # the stock's silhouette fills about 1 / _MARGIN of the frame


def _pyvista():
    import pyvista as pv

    pv.OFF_SCREEN = True
    try:  # VTK probes for an X server first and warns on stderr when there is none
        from vtkmodules.vtkCommonCore import vtkLogger

        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    except ImportError:  # pragma: no cover - older VTK
        pass
    return pv


def _temporary_name(path: str) -> str:
    folder, name = os.path.split(path)
    stem, ext = os.path.splitext(name)
    # keep the extension: writers choose the format by it
    return os.path.join(folder, f".{stem}.tmp{os.getpid()}{ext or '.png'}")


def _silhouette_half_extents(bounds: np.ndarray, direction: np.ndarray, up: np.ndarray):
    """Half width and half height of the box `bounds` projected along `direction`."""
    right = np.cross(direction, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, direction)
    corners = np.array([[bounds[i >> k & 1, k] for k in range(3)] for i in range(8)])
    centred = corners - corners.mean(axis=0)
    return np.abs(centred @ right).max(), np.abs(centred @ true_up).max()


def render_frame(mesh, path, *, cut: int, triangles: int, removed: float,
                 image_size: Sequence[int] = (800, 600), tool_mesh=None, bounds=None) -> None:
    """Write a PNG of the workpiece, rendered offscreen, with a one-line caption.

    mesh       : millsim.geometry.mesh.Mesh, the workpiece
    path       : where the PNG goes (written atomically)
    cut        : cut number for the caption
    triangles  : triangle count for the caption
    removed    : removed volume so far, mm³, for the caption
    image_size : (width, height) pixels
    tool_mesh  : optional Mesh of the cutter, already placed where it is (drawn in orange)
    bounds     : (2, 3) float, min and max corner the camera frames; pass the stock's bounds so
                 that every frame of a run has the same camera (default: the mesh's bounds)
    """
    pv = _pyvista()
    path = os.fspath(path)
    width, height = (int(v) for v in image_size)
    bounds = np.asarray(mesh.bounds if bounds is None else bounds, dtype=np.float64).reshape(2, 3)

    plotter = pv.Plotter(off_screen=True, window_size=(width, height))
    tmp = _temporary_name(path)
    try:
        plotter.set_background(BACKGROUND)
        if not mesh.is_empty:
            plotter.add_mesh(mesh.to_pyvista(), color=WORKPIECE_COLOR, smooth_shading=False,
                             specular=0.2, name="workpiece")
        if tool_mesh is not None and not tool_mesh.is_empty:
            plotter.add_mesh(tool_mesh.to_pyvista(), color=TOOL_COLOR, smooth_shading=True,
                             opacity=0.9, name="tool")
        caption = f"cut {cut:,} · {triangles:,} triangles · removed {removed:,.3f} mm³"
        plotter.add_text(caption, position="upper_left", font_size=max(6, min(14, width // 70)),
                         color=TEXT_COLOR, name="caption")

        centre = bounds.mean(axis=0)
        diagonal = float(np.linalg.norm(bounds[1] - bounds[0])) or 1.0
        up = np.array([0.0, 0.0, 1.0])
        camera = plotter.camera
        camera.focal_point = tuple(centre)
        camera.position = tuple(centre + 3.0 * diagonal * _VIEW_DIRECTION)
        camera.up = tuple(up)
        camera.enable_parallel_projection()
        half_w, half_h = _silhouette_half_extents(bounds, -_VIEW_DIRECTION, up)
        # parallel scale is half the view height; widen it if the width limits instead
        camera.parallel_scale = _MARGIN * max(half_h, half_w * height / width, 1e-9)
        camera.clipping_range = (0.01 * diagonal, 10.0 * diagonal)
        plotter.screenshot(tmp)
        os.replace(tmp, path)
    finally:
        plotter.close()
        if os.path.exists(tmp):
            os.remove(tmp)


def render_growth(cuts, triangles, volumes, path) -> None:
    """Write `growth.png`: triangle count (top) and stock volume (bottom) against the cut number.

    cuts, triangles, volumes : (n,) sequences (int, int, float mm³), one entry per cut
    path : where the PNG goes (written atomically)

    Drawn with matplotlib's Agg canvas (no display, no pyplot state).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import EngFormatter

    path = os.fspath(path)
    cuts = np.asarray(cuts, dtype=np.float64).ravel()
    triangles = np.asarray(triangles, dtype=np.float64).ravel()
    volumes = np.asarray(volumes, dtype=np.float64).ravel()
    if not len(cuts) == len(triangles) == len(volumes):
        raise ValueError(f"cuts, triangles and volumes differ in length: "
                         f"{len(cuts)}, {len(triangles)}, {len(volumes)}")

    figure = Figure(figsize=(8, 6), dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    top, bottom = figure.subplots(2, 1, sharex=True)
    top.plot(cuts, triangles, color="tab:blue", linewidth=1.2)
    top.set_ylabel("triangles")
    top.yaxis.set_major_formatter(EngFormatter(sep=""))
    top.set_title("workpiece growth")
    bottom.plot(cuts, volumes, color="tab:orange", linewidth=1.2)
    bottom.set_ylabel("stock volume (mm³)")
    bottom.set_xlabel("cut")
    for axes in (top, bottom):
        axes.grid(True, alpha=0.3)
    if not len(cuts):
        top.text(0.5, 0.5, "no cuts", transform=top.transAxes, ha="center", va="center")

    tmp = _temporary_name(path)
    try:
        figure.savefig(tmp, format="png")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)

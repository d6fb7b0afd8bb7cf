"""Offscreen rendering: frames show the workpiece (numbers on pixels, no stored images), growth.png exists."""
from __future__ import annotations

import os

import numpy as np
import pytest
from matplotlib.image import imread

from millsim.job import render
from millsim.geometry.mesh import Mesh

SIZE = (240, 180)


def pixels(path) -> np.ndarray:
    """(h, w, 3) float RGB in [0, 1]."""
    image = imread(str(path))
    if image.dtype != np.float32 and image.dtype != np.float64:
        image = image / 255.0
    return image[..., :3]


def differs_from(image: np.ndarray, colour) -> np.ndarray:
    return np.abs(image - np.asarray(colour)).max(axis=-1) > 0.02


@pytest.fixture(scope="module")
def stock():
    return Mesh.box([0, 0, -20], [60, 40, 0])


def test_frame_draws_the_workpiece(tmp_path, stock):
    path = tmp_path / "frame.png"
    render.render_frame(stock, path, cut=12, triangles=12, removed=3.5, image_size=SIZE)
    image = pixels(path)
    assert image.shape == (SIZE[1], SIZE[0], 3)
    drawn = differs_from(image, render.BACKGROUND)
    assert drawn.mean() > 0.25, drawn.mean()    # the box fills a good part of the frame
    assert drawn.mean() < 0.95                  # and the background is still visible
    # the box is framed: centre drawn, corners background
    h, w = drawn.shape
    assert drawn[h // 2, w // 2]
    assert not drawn[-1, 0] and not drawn[-1, -1]
    assert sorted(os.listdir(tmp_path)) == ["frame.png"]  # no temporary left behind


def test_frames_with_the_same_bounds_are_comparable(tmp_path, stock):
    small = Mesh.box([10, 10, -10], [50, 30, 0])
    a, b, c = (tmp_path / f"{n}.png" for n in "abc")
    render.render_frame(stock, a, cut=1, triangles=12, removed=0.0, image_size=SIZE, bounds=stock.bounds)
    render.render_frame(small, b, cut=1, triangles=12, removed=0.0, image_size=SIZE, bounds=stock.bounds)
    render.render_frame(small, c, cut=1, triangles=12, removed=0.0, image_size=SIZE)
    drawn_a, drawn_b, drawn_c = (differs_from(pixels(p), render.BACKGROUND).mean() for p in (a, b, c))
    # same camera: the smaller block covers fewer pixels; its own camera would fill the frame
    assert drawn_b < 0.7 * drawn_a
    assert drawn_c > 1.3 * drawn_b


def test_tool_is_drawn(tmp_path, stock):
    tool = Mesh.box([-3, -3, 0], [3, 3, 30]).transformed(translation=[30, 20, -2])
    path = tmp_path / "tool.png"
    render.render_frame(stock, path, cut=5, triangles=12, removed=1.0, image_size=SIZE, tool_mesh=tool,
                        bounds=stock.bounds)
    image = pixels(path)
    orange = (image[..., 0] > image[..., 2] + 0.2)   # the tool colour is red-dominant, the stock grey
    assert orange.mean() > 0.005


def test_empty_mesh_renders_background_and_caption(tmp_path, stock):
    path = tmp_path / "empty.png"
    render.render_frame(Mesh.empty(), path, cut=0, triangles=0, removed=0.0, image_size=SIZE,
                        bounds=stock.bounds)
    drawn = differs_from(pixels(path), render.BACKGROUND)
    assert 0 < drawn.mean() < 0.05   # only the caption


def test_growth_plot(tmp_path):
    path = tmp_path / "growth.png"
    cuts = np.arange(1, 101)
    render.render_growth(cuts, 12 + 40 * cuts, 48000.0 - 3.0 * cuts, path)
    image = pixels(path)
    assert image.shape == (600, 800, 3)
    assert differs_from(image, (1, 1, 1)).mean() > 0.02
    assert sorted(os.listdir(tmp_path)) == ["growth.png"]


def test_growth_plot_without_cuts(tmp_path):
    path = tmp_path / "growth.png"
    render.render_growth([], [], [], path)
    assert path.stat().st_size > 0


def test_growth_plot_needs_equal_lengths(tmp_path):
    with pytest.raises(ValueError):
        render.render_growth([1, 2], [1], [1, 2], tmp_path / "growth.png")
    assert not os.listdir(tmp_path)

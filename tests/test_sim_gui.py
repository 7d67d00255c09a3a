"""The Baxter cell's GUI on a virtual X server: the view aimed at the table, no panels,
and the planned grasp drawn.

Xvfb picks a free display itself (``-displayfd``); the cell's OpenGL window is then
screenshot with ImageMagick's ``import``. ``scripts/bootstrap.sh`` installs both with
the sim extra, so their absence is a failure, not a skip.
"""

from __future__ import annotations

import os
import select
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from client.sim import gui
from client.sim.simulation import BaxterCell, CellConfig
from service.core.transform import Transform

SCREEN = (1280, 800)
START_TIMEOUT_S = 10.0
RENDER_TIMEOUT_S = 10.0


@pytest.fixture(scope="module")
def display() -> Iterator[str]:
    """A fresh Xvfb; its display name (":N")."""
    xvfb = shutil.which("Xvfb")
    assert xvfb is not None, "Xvfb missing: scripts/bootstrap.sh installs it with the sim extra"
    read_fd, write_fd = os.pipe()
    server = subprocess.Popen(
        [xvfb, "-displayfd", str(write_fd), "-screen", "0", f"{SCREEN[0]}x{SCREEN[1]}x24", "-nolisten", "tcp"],
        pass_fds=(write_fd,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write_fd)
    try:
        ready, _, _ = select.select([read_fd], [], [], START_TIMEOUT_S)
        assert ready, f"Xvfb wrote no display number within {START_TIMEOUT_S} s"
        number = _read_line(read_fd)
        assert number.isdigit(), f"Xvfb wrote {number!r} for its display"
        yield f":{number}"
    finally:
        server.terminate()
        try:
            server.wait(timeout=5)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


def _read_line(fd: int) -> str:
    with open(fd, closefd=True) as stream:
        return stream.readline().strip()


def screenshot(display: str, path: Path) -> np.ndarray:
    """The whole screen, (H, W, 3) uint8."""
    subprocess.run(["import", "-display", display, "-window", "root", str(path)], check=True, timeout=20)
    image = np.asarray(matplotlib.image.imread(path))
    if image.ndim == 2:  # ImageMagick writes a screen with no colour on it (say, still black) as grey
        image = np.stack([image] * 3, axis=-1)
    return np.round(image[..., :3] * 255).astype(np.uint8)


def window(shot: np.ndarray) -> np.ndarray:
    """The part of the screen the GUI's window covers: the bounding box of the pixels
    that are not the bare (black) root window."""
    rows, cols = np.nonzero(shot.any(axis=2))
    assert rows.size, "the screen is all black: the GUI drew no window"
    return shot[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]


def chromaticity_match(image: np.ndarray, rgb: np.ndarray, tol: float = 0.03) -> np.ndarray:
    """Pixels of ``rgb``'s hue at any brightness (the table is lit, so shaded): (H, W) bool."""
    pixels = image.astype(float)
    total = pixels.sum(axis=2, keepdims=True)
    chroma = pixels / np.maximum(total, 1.0)
    target = rgb / rgb.sum()
    return (np.abs(chroma - target).max(axis=2) < tol) & (total[..., 0] > 60)


def color_match(image: np.ndarray, rgb: tuple[float, float, float], tol: int = 40) -> np.ndarray:
    """Pixels of exactly ``rgb`` (0-1), give or take ``tol`` per channel: debug lines are unlit."""
    return np.abs(image.astype(int) - np.round(np.asarray(rgb) * 255)).max(axis=2) <= tol


def test_gui_aims_at_the_table_and_draws_the_grasp(display: str, monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("DISPLAY", display)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with BaxterCell(CellConfig(gui=True)) as cell:
        assert cell.gui
        table_rgb = np.asarray(cell.p.getVisualShapeData(cell.table)[0][7][:3])
        # Straight down onto the table centre, 10 cm above it, jaws closing along y.
        approach, closing = np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])
        rotation = Rotation.from_matrix(np.column_stack([approach, closing, np.cross(approach, closing)]))
        T_world_grasp = Transform(rotation, cell.config.center + [0.0, 0.0, 0.1])
        cell.draw_grasp(T_world_grasp * Transform(translation=[0.0, 0.1, 0.0]), 0.03)
        first = list(cell.grasp_drawing.items)
        cell.draw_grasp(T_world_grasp, 0.04)
        # The second grasp replaced the first one's lines.
        assert cell.grasp_drawing.items == first
        assert len(first) == len(gui.gripper_segments(0.04)) + len(gui.approach_segments())

        deadline = time.monotonic() + RENDER_TIMEOUT_S
        while True:
            cell.step(10)
            shot = window(screenshot(display, tmp_path / "gui.png"))
            grasp_pixels = int(color_match(shot, gui.GRASP_RGB).sum())
            if grasp_pixels > 0 or time.monotonic() > deadline:
                break

    table_fraction = float(chromaticity_match(shot, table_rgb).mean())
    approach_pixels = int(color_match(shot, gui.APPROACH_RGB).sum())
    print(
        f"window {shot.shape[1]}x{shot.shape[0]}, table {table_fraction:.0%}, grasp {grasp_pixels} px, "
        f"approach {approach_pixels} px: {tmp_path / 'gui.png'}"
    )
    # PyBullet's window (1024 x 768 by default) with no panels: all of it is the 3D view.
    assert shot.shape[0] >= 600 and shot.shape[1] >= 800
    assert table_fraction > 0.45
    assert grasp_pixels > 500
    assert approach_pixels > 100

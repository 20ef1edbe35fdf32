"""Rendering: what the frame shows, the overlay hook, the camera, and a real window under Xvfb
compared pixel for pixel with the rgb_array frame."""

import os
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import gt_tracking_env
from gt_tracking_env.rendering import CONTACT_COLOUR, PALETTE, THRESHOLD_COLOUR, Frame, Renderer

ROOT = Path(__file__).resolve().parents[1]


def count(image, rgb):
    return int(np.all(image == np.array(rgb, dtype=np.uint8), axis=-1).sum())


def frame(n=3, contacts=None, overlay=None, spread=1.0):
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    positions = 5.0 + spread * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return Frame(positions=positions, headings=angles, target=np.array([5.0, 5.0]), slots=positions + 0.1,
                 centre=positions.mean(axis=0), step=12, time=1.2, costs=np.linspace(6, 9, n),
                 contacts=np.zeros(n, bool) if contacts is None else np.asarray(contacts),
                 threshold=7.96, overlay=overlay or {})


def renderer(arena=(0.0, 0.0, 10.0, 10.0), camera="auto"):
    route = np.array([[1.0, 1.0], [9.0, 9.0]])
    return Renderer(route, np.array([[2.0, 7.0]]), arena, 0.09, 0.1, "rgb_array", 30, camera=camera)


def test_frame_shows_robots_costs_threshold_and_contacts():
    quiet = renderer().draw(frame())
    assert quiet.shape == (720, 1280, 3) and quiet.dtype == np.uint8
    for i in range(3):
        assert count(quiet[:, :720], PALETTE[i]) > 20  # robot disc in the arena view
        assert count(quiet[:, 720:], PALETTE[i]) > 100  # its cost bar in the panel
    assert count(quiet, THRESHOLD_COLOUR) > 0 and count(quiet, CONTACT_COLOUR) == 0
    bumped = renderer().draw(frame(contacts=[False, True, False]))
    assert count(bumped[:, :720], CONTACT_COLOUR) > 10  # the ring around robot 1


def test_overlay_reaches_the_panel_and_bad_overlays_are_refused():
    r = renderer()
    plain = r.draw(frame())
    with_mode = r.draw(frame(overlay={"policy": "switching", "mode": "stackelberg", "leader": 2, "messages": 4}))
    assert np.any(plain[:, 720:] != with_mode[:, 720:]) and np.array_equal(plain[:, :700], with_mode[:, :700])
    env = gt_tracking_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="overlay must be a mapping"):
        env.unwrapped.set_overlay(["stackelberg"])
    env.unwrapped.set_overlay({"mode": "nash"})
    assert env.render().shape == (720, 1280, 3)


def test_camera_follows_the_team_in_a_large_arena():
    f = frame(n=16, spread=0.8)
    follow = renderer(arena=(-30.0, -30.0, 30.0, 30.0))
    assert follow.follow
    follow.draw(f)
    pixels = np.array([follow._px(p) for p in f.positions])
    assert (pixels >= 0).all() and (pixels < 720).all()
    assert np.ptp(pixels[:, 0]) > 150  # the team fills the view, not a dot in a 60 m arena
    fixed = renderer(arena=(-30.0, -30.0, 30.0, 30.0), camera="arena")
    fixed.draw(f)
    assert np.ptp(np.array([fixed._px(p) for p in f.positions])[:, 0]) < 40
    with pytest.raises(ValueError, match="camera"):
        gt_tracking_env.parallel_env(camera="drone")


def test_rendering_off_draws_nothing():
    env = gt_tracking_env.parallel_env()
    env.reset(seed=0)
    for _ in range(5):
        env.step({a: 1 for a in env.agents})
    assert env.unwrapped._renderer is None


def _framebuffer(path: Path) -> np.ndarray:
    """RGB pixels of an Xvfb -fbdir screen file (XWD, 32 bits per pixel, LSB first)."""
    raw = path.read_bytes()
    header = struct.unpack(">25I", raw[:100])
    size, width, height, byte_order, bpp, line, ncolors = (header[0], header[4], header[5], header[7], header[11],
                                                           header[12], header[19])
    assert bpp == 32 and byte_order == 0, header
    pixels = np.frombuffer(raw, np.uint8, count=line * height, offset=size + 12 * ncolors).reshape(height, line)
    return pixels[:, : width * 4].reshape(height, width, 4)[..., [2, 1, 0]]


WINDOW = """
import os, sys, time
import numpy as np, pygame
import gt_tracking_env
env = gt_tracking_env.parallel_env(render_mode="human")
env.reset(seed=0)
for _ in range(30):
    env.step({a: 1 for a in env.agents})  # human mode draws at every step, at the env's fps
env.render()
surface = env.unwrapped._renderer.surface
np.save(sys.argv[1], np.frombuffer(pygame.image.tobytes(surface, "RGB"), np.uint8).reshape(720, 1280, 3))
open(sys.argv[1] + ".drawn", "w").close()
for _ in range(400):
    if os.path.exists(sys.argv[1] + ".done"):
        break
    time.sleep(0.05)
env.close()
env.close()
"""


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("Xvfb") is None, reason="Xvfb not installed (apt-get install xvfb)")
def test_human_window_under_xvfb_shows_the_rgb_array_frame(tmp_path):
    display = f":{90 + os.getpid() % 9}"
    server = subprocess.Popen(["Xvfb", display, "-screen", "0", "1280x720x24", "-fbdir", str(tmp_path),
                               "-nolisten", "tcp"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    child = None
    try:
        time.sleep(1.0)
        env = {**os.environ, "DISPLAY": display, "SDL_VIDEODRIVER": "x11"}
        reference = tmp_path / "frame.npy"
        child = subprocess.Popen([sys.executable, "-c", WINDOW, str(reference)], env=env, cwd=ROOT)
        deadline = time.monotonic() + 60
        while not Path(str(reference) + ".drawn").exists():
            assert child.poll() is None and time.monotonic() < deadline, "the window process ended or hung"
            time.sleep(0.1)
        time.sleep(0.3)
        screen = _framebuffer(tmp_path / "Xvfb_screen0")
        np.testing.assert_array_equal(screen[:720, :1280], np.load(reference))
        Path(str(reference) + ".done").touch()
        assert child.wait(30) == 0  # the window closes cleanly (twice)
    finally:
        if child is not None and child.poll() is None:
            child.kill()
        server.kill()
        server.wait()

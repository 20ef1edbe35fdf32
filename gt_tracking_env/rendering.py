"""Pygame frames of the env: the arena on the left, a panel of costs and modes on the right.

The arena view shows the walls, a 1 m scale bar, the route, the obstacles, each robot with its
heading, number, recent trail and a line to its formation slot, the team centre, the target,
and a red ring on every robot whose contact began this step. The panel shows the step and the
simulated time, each robot's cost I_i as a bar with I_MAX and the threshold Ith marked, the
contacts so far, and — when a controller reports them through `env.unwrapped.set_overlay(info)`
— its mode, leader and messages. Robot colours are the evaluation figures' (`PALETTE`).

The camera shows the whole arena when it is small (the paper scenario) and follows the team
when it is large (random scenarios, large teams); `camera="arena"` or `"follow"` forces one.
`rgb_array` needs no display; `human` opens a window (under `SDL_VIDEODRIVER=dummy` headless).
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

from .palette import PALETTE  # noqa: E402 - the evaluation figures' colours
TARGET_COLOUR = (214, 39, 40)
OBSTACLE_COLOUR = (90, 90, 90)
ROUTE_COLOUR = (235, 185, 185)
WALL_COLOUR = (60, 60, 60)
CONTACT_COLOUR = (230, 20, 20)
THRESHOLD_COLOUR = (170, 0, 120)
BACKGROUND = (255, 255, 255)
PANEL_BACKGROUND = (246, 246, 246)
TEXT = (30, 30, 30)
TRAIL_LENGTH = 300
#: Frame size (W, H): a square arena view of H × H and the panel beside it.
FRAME_SIZE = (1280, 720)
from .config import CAMERAS  # noqa: E402
#: Arenas whose larger side exceeds this [m] are followed by the "auto" camera.
FOLLOW_ABOVE = 14.0


def colour(i: int) -> tuple[int, int, int]:
    return PALETTE[i % len(PALETTE)]


@dataclass(frozen=True)
class Frame:
    """What to draw: world-frame arrays in metres, and the panel's numbers."""

    positions: np.ndarray  # (N, 2)
    headings: np.ndarray  # (N,)
    target: np.ndarray  # (2,)
    slots: np.ndarray  # (N, 2)
    centre: np.ndarray  # (2,)
    step: int = 0
    time: float = 0.0
    costs: np.ndarray | None = None  # (N,) realised I_i
    contacts: np.ndarray | None = None  # (N,) contacts that began this step
    threshold: float | None = None  # Ith
    overlay: Mapping[str, Any] = field(default_factory=dict)  # a controller's info


class Renderer:
    """Draws frames of one scenario to a pygame surface (and a window in `human` mode).

    Args:
        route: target waypoints (P, 2); obstacles: (M, 2); arena: (x0, y0, x1, y1) [m].
        robot_radius, obstacle_radius: disc radii [m].
        mode: "human" or "rgb_array"; fps: frame rate of the window in human mode.
        camera: "auto" (whole arena if small, else follow the team), "arena" or "follow".
        size: frame size (W, H) in pixels; the arena view is H × H.
    """

    def __init__(
        self,
        route: np.ndarray,
        obstacles: np.ndarray,
        arena: tuple[float, float, float, float],
        robot_radius: float,
        obstacle_radius: float,
        mode: str,
        fps: int,
        camera: str = "auto",
        size: tuple[int, int] = FRAME_SIZE,
    ) -> None:
        if camera not in CAMERAS:
            raise ValueError(f"camera must be one of {list(CAMERAS)}, got {camera!r}")
        self.route, self.obstacles, self.arena = np.asarray(route), np.asarray(obstacles), arena
        self.robot_radius, self.obstacle_radius = robot_radius, obstacle_radius
        self.mode, self.fps = mode, fps
        x0, y0, x1, y1 = arena
        self.follow = camera == "follow" or (camera == "auto" and max(x1 - x0, y1 - y0) > FOLLOW_ABOVE)
        self.size = size
        self.view = size[1]  # the arena view is view × view pixels
        self.trails: list[deque] = []
        self.contacts_seen = 0
        self.window: pygame.Surface | None = None
        self.clock: pygame.time.Clock | None = None
        self.closed_by_user = False
        self.surface = pygame.Surface(size)
        if not pygame.font.get_init():
            pygame.font.init()
        self.font = pygame.font.Font(None, 22)
        self.small = pygame.font.Font(None, 18)
        self._text_cache: dict[tuple, pygame.Surface] = {}
        self._camera(np.array([(x0 + x1) / 2, (y0 + y1) / 2]), max(x1 - x0, y1 - y0) * 1.02)

    # --- camera -----------------------------------------------------------------------------

    def _camera(self, centre: np.ndarray, span: float) -> None:
        self.scale = self.view / span  # pixels per metre
        self.origin = centre - span / 2  # world point at the view's lower-left corner

    def _follow(self, frame: Frame) -> None:
        points = np.vstack([frame.positions, frame.target[None], frame.slots])
        centre = (points.min(axis=0) + points.max(axis=0)) / 2
        span = max(6.0, float((points.max(axis=0) - points.min(axis=0)).max()) + 2.0)
        self._camera(centre, span)

    def _px(self, point: np.ndarray) -> tuple[int, int]:
        return (int(round((point[0] - self.origin[0]) * self.scale)),
                int(round(self.view - (point[1] - self.origin[1]) * self.scale)))

    def _pxs(self, points: np.ndarray) -> list[list[int]]:
        """`_px` of many points (K, 2) at once."""
        p = np.asarray(points, dtype=float)
        x = np.rint((p[:, 0] - self.origin[0]) * self.scale)
        y = np.rint(self.view - (p[:, 1] - self.origin[1]) * self.scale)
        return np.stack([x, y], axis=1).astype(int).tolist()

    def _len(self, metres: float) -> int:
        return max(1, int(round(metres * self.scale)))

    # --- drawing ------------------------------------------------------------------------------

    def reset_trails(self, n_robots: int) -> None:
        self.trails = [deque(maxlen=TRAIL_LENGTH) for _ in range(n_robots)]
        self.contacts_seen = 0

    def _text(self, text: str, colour_: tuple[int, int, int] = TEXT, small: bool = False) -> pygame.Surface:
        key = (text, colour_, small)
        cached = self._text_cache.get(key)
        if cached is None:
            if len(self._text_cache) > 512:
                self._text_cache.clear()
            cached = (self.small if small else self.font).render(text, True, colour_)
            self._text_cache[key] = cached
        return cached

    def draw(self, frame: Frame) -> np.ndarray | None:
        """Draw one frame; returns an (H, W, 3) uint8 image in rgb_array mode, else None."""
        if len(self.trails) != len(frame.positions):
            self.reset_trails(len(frame.positions))
        for trail, p in zip(self.trails, frame.positions):
            trail.append(np.array(p, dtype=float))
        if frame.contacts is not None:
            self.contacts_seen += int(np.sum(frame.contacts))
        if self.follow:
            self._follow(frame)
        surf = self.surface
        surf.fill(BACKGROUND)
        self._draw_arena(surf, frame)
        self._draw_panel(surf, frame)
        if self.mode == "human":
            return self._show(surf)
        # row-major RGB bytes: 7x faster than surfarray.array3d + transpose at 720p
        w, h = self.size
        return np.frombuffer(pygame.image.tobytes(surf, "RGB"), dtype=np.uint8).reshape(h, w, 3).copy()

    def _draw_arena(self, surf: pygame.Surface, frame: Frame) -> None:
        view = pygame.Rect(0, 0, self.view, self.view)
        surf.set_clip(view)
        x0, y0, x1, y1 = self.arena
        corners = [self._px(np.array(c)) for c in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
        pygame.draw.lines(surf, WALL_COLOUR, True, corners, 3)
        pygame.draw.lines(surf, ROUTE_COLOUR, False, self._pxs(self.route), 3)
        for o in self.obstacles:
            pygame.draw.circle(surf, OBSTACLE_COLOUR, self._px(o), self._len(self.obstacle_radius))
        r_robot = max(3, self._len(self.robot_radius))
        for i, (trail, slot, p) in enumerate(zip(self.trails, frame.slots, frame.positions)):
            c = colour(i)
            light = tuple(255 - (255 - v) // 2 for v in c)
            if len(trail) > 1:
                pygame.draw.lines(surf, light, False, self._pxs(np.array(trail)), 2)
            pygame.draw.line(surf, light, self._px(p), self._px(slot), 1)
            pygame.draw.circle(surf, c, self._px(slot), r_robot, 1)
        pygame.draw.circle(surf, TARGET_COLOUR, self._px(frame.target), r_robot)
        cx, cy = self._px(frame.centre)
        pygame.draw.line(surf, TEXT, (cx - 6, cy), (cx + 6, cy), 2)
        pygame.draw.line(surf, TEXT, (cx, cy - 6), (cx, cy + 6), 2)
        for i, (p, h) in enumerate(zip(frame.positions, frame.headings)):
            centre = self._px(p)
            pygame.draw.circle(surf, colour(i), centre, r_robot)
            tip = self._px(p + 1.6 * self.robot_radius * np.array([math.cos(h), math.sin(h)]))
            pygame.draw.line(surf, TEXT, centre, tip, 2)
            label = self._text(str(i), colour(i), small=True)
            surf.blit(label, (centre[0] + r_robot + 2, centre[1] - r_robot - 10))
            if frame.contacts is not None and frame.contacts[i]:
                pygame.draw.circle(surf, CONTACT_COLOUR, centre, r_robot + 5, 2)
        # scale bar: 1 m (or 5 m when 1 m is too short to read)
        metres = 1.0 if self.scale >= 40 else 5.0
        y = self.view - 20
        pygame.draw.line(surf, TEXT, (15, y), (15 + self._len(metres), y), 3)
        surf.blit(self._text(f"{metres:g} m", small=True), (15, y - 18))
        surf.set_clip(None)

    def _draw_panel(self, surf: pygame.Surface, frame: Frame) -> None:
        left = self.view
        width = self.size[0] - left
        if width <= 0:
            return
        pygame.draw.rect(surf, PANEL_BACKGROUND, pygame.Rect(left, 0, width, self.size[1]))
        x, y = left + 16, 14
        surf.blit(self._text(f"step {frame.step}    t = {frame.time:.1f} s"), (x, y))
        y += 28
        overlay = frame.overlay or {}
        mode = overlay.get("mode")
        if mode is not None:
            name = overlay.get("policy")
            line = f"{name}: {mode}" if name else f"mode: {mode}"
            if overlay.get("leader") is not None:
                line += f", leader robot_{overlay['leader']}"
            surf.blit(self._text(line), (x, y))
            y += 22
            if overlay.get("messages") is not None:
                surf.blit(self._text(f"messages this step: {overlay['messages']}", small=True), (x, y))
                y += 18
        surf.blit(self._text(f"contacts so far: {self.contacts_seen}", small=True), (x, y))
        y += 26
        costs = frame.costs
        if costs is None or not len(costs):
            return
        i_max = float(np.max(costs))
        threshold = frame.threshold
        top = max(i_max, threshold or 0.0) * 1.25 or 1.0
        surf.blit(self._text("cost I_i (bar), I_MAX (black), Ith (dashed)", small=True), (x, y))
        y += 20
        bar_x, bar_w = x + 70, width - 110
        rows = len(costs)
        bar_h = max(4, min(22, (self.size[1] - y - 20) // max(rows, 1) - 4))
        y0 = y
        for i, c in enumerate(costs.tolist()):
            surf.blit(self._text(f"robot_{i}", colour(i), small=True), (x, y + max(0, bar_h // 2 - 7)))
            length = int(bar_w * min(c, top) / top)
            pygame.draw.rect(surf, colour(i), pygame.Rect(bar_x, y, max(1, length), bar_h))
            if bar_h >= 14:
                surf.blit(self._text(f"{c:.2f}", small=True), (bar_x + length + 4, y + bar_h // 2 - 7))
            y += bar_h + 4
        mx = bar_x + int(bar_w * min(i_max, top) / top)
        pygame.draw.line(surf, TEXT, (mx, y0 - 2), (mx, y), 2)
        surf.blit(self._text(f"I_MAX {i_max:.2f}", small=True), (mx + 3, y + 2))
        if threshold is not None:
            tx = bar_x + int(bar_w * min(threshold, top) / top)
            for yy in range(y0 - 2, y, 8):
                pygame.draw.line(surf, THRESHOLD_COLOUR, (tx, yy), (tx, min(yy + 4, y)), 2)
            surf.blit(self._text(f"Ith {threshold:.2f}", THRESHOLD_COLOUR, small=True), (tx + 3, y + 18))

    def _show(self, surf: pygame.Surface) -> None:
        if self.closed_by_user:
            return None
        if self.window is None:
            pygame.display.init()
            pygame.display.set_caption("gt-tracking-env")
            self.window = pygame.display.set_mode(self.size)
            self.clock = pygame.time.Clock()
        for event in pygame.event.get():
            if event.type == pygame.QUIT:  # the user closed the window: stop drawing, no error
                self.close()
                self.closed_by_user = True
                return None
        self.window.blit(surf, (0, 0))
        pygame.display.flip()
        assert self.clock is not None
        self.clock.tick(self.fps)
        return None

    def close(self) -> None:
        if self.window is not None:
            pygame.display.quit()
            self.window = None
            self.clock = None

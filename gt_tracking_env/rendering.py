"""Pygame drawing of a world snapshot: robots with headings, target, route, obstacles,
formation slots, team centre and short trails. Works headless (`rgb_array` needs no display;
`human` under `SDL_VIDEODRIVER=dummy`)."""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

ROBOT_COLOURS = [
    (31, 119, 180), (44, 160, 44), (148, 103, 189), (255, 127, 14), (23, 190, 207),
    (140, 86, 75), (227, 119, 194), (188, 189, 34),
]
TARGET_COLOUR = (214, 39, 40)
OBSTACLE_COLOUR = (90, 90, 90)
ROUTE_COLOUR = (230, 170, 170)
BACKGROUND = (255, 255, 255)
TRAIL_LENGTH = 300


@dataclass(frozen=True)
class Frame:
    """What to draw: world-frame arrays in metres."""

    positions: np.ndarray  # (N, 2)
    headings: np.ndarray  # (N,)
    target: np.ndarray  # (2,)
    slots: np.ndarray  # (N, 2)
    centre: np.ndarray  # (2,)


class Renderer:
    """Draws frames of one scenario to a pygame surface (and a window in `human` mode).

    Args:
        route: target waypoints (P, 2); obstacles: (M, 2); arena: (x0, y0, x1, y1) [m].
        robot_radius, obstacle_radius: disc radii [m].
        mode: "human" or "rgb_array"; fps: frame rate of the window in human mode.
        width: image width in pixels (height follows the arena's aspect ratio).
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
        width: int = 720,
    ) -> None:
        self.route, self.obstacles, self.arena = route, obstacles, arena
        self.robot_radius, self.obstacle_radius = robot_radius, obstacle_radius
        self.mode, self.fps = mode, fps
        x0, y0, x1, y1 = arena
        self.scale = width / (x1 - x0)
        self.size = (width, max(1, int(round((y1 - y0) * self.scale))))
        self.trails: list[deque] = []
        self.window: pygame.Surface | None = None
        self.clock: pygame.time.Clock | None = None
        self.surface = pygame.Surface(self.size)

    def reset_trails(self, n_robots: int) -> None:
        self.trails = [deque(maxlen=TRAIL_LENGTH) for _ in range(n_robots)]

    def _px(self, point: np.ndarray) -> tuple[int, int]:
        x0, y0, _, _ = self.arena
        return (
            int(round((point[0] - x0) * self.scale)),
            int(round(self.size[1] - (point[1] - y0) * self.scale)),
        )

    def draw(self, frame: Frame) -> np.ndarray | None:
        """Draw one frame; returns an (H, W, 3) uint8 image in rgb_array mode, else None."""
        if len(self.trails) != len(frame.positions):
            self.reset_trails(len(frame.positions))
        for trail, p in zip(self.trails, frame.positions):
            trail.append(self._px(p))
        surf = self.surface
        surf.fill(BACKGROUND)
        pygame.draw.lines(surf, ROUTE_COLOUR, False, [self._px(p) for p in self.route], 2)
        r_robot = max(2, int(round(self.robot_radius * self.scale)))
        for o in self.obstacles:
            pygame.draw.circle(
                surf, OBSTACLE_COLOUR, self._px(o), max(2, int(round(self.obstacle_radius * self.scale)))
            )
        for i, (trail, slot) in enumerate(zip(self.trails, frame.slots)):
            colour = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
            if len(trail) > 1:
                pygame.draw.lines(surf, tuple(200 - (200 - c) // 2 for c in colour), False, list(trail), 1)
            pygame.draw.circle(surf, colour, self._px(slot), r_robot, 1)
        pygame.draw.circle(surf, TARGET_COLOUR, self._px(frame.target), r_robot)
        cx, cy = self._px(frame.centre)
        pygame.draw.line(surf, (0, 0, 0), (cx - 5, cy), (cx + 5, cy), 1)
        pygame.draw.line(surf, (0, 0, 0), (cx, cy - 5), (cx, cy + 5), 1)
        for i, (p, h) in enumerate(zip(frame.positions, frame.headings)):
            colour = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
            centre = self._px(p)
            pygame.draw.circle(surf, colour, centre, r_robot)
            tip = self._px(p + 1.6 * self.robot_radius * np.array([np.cos(h), np.sin(h)]))
            pygame.draw.line(surf, (0, 0, 0), centre, tip, 2)

        if self.mode == "human":
            if self.window is None:
                pygame.display.init()
                pygame.display.set_caption("gt-tracking-env")
                self.window = pygame.display.set_mode(self.size)
                self.clock = pygame.time.Clock()
            pygame.event.pump()
            self.window.blit(surf, (0, 0))
            pygame.display.flip()
            assert self.clock is not None
            self.clock.tick(self.fps)
            return None
        return np.transpose(pygame.surfarray.array3d(surf), (1, 0, 2)).copy()

    def close(self) -> None:
        if self.window is not None:
            pygame.display.quit()
            self.window = None
            self.clock = None

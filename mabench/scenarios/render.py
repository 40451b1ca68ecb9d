"""Offscreen rendering with highway-env's road and vehicle graphics, plus routes and plans.

highway-env's ``EnvViewer`` draws nothing when ``SDL_VIDEODRIVER=dummy`` (needed on a
headless machine), so mabench draws on a plain pygame surface with highway-env's
``WorldSurface``/``RoadGraphics``/``VehicleGraphics`` and adds each agent's route and, when
given, its planned trajectory. The view comes from the scenario class: ``render_scale``
[px/m] and ``render_centre`` (a fixed point [m], or None to follow the ego).
"""

from __future__ import annotations

import os
import sys

import numpy as np

if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux"):
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless: draw offscreen, open no window
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

SIZE = (600, 600)  #: [px]
ROUTE_COLOR = (255, 215, 0)
PLAN_COLOR = (255, 60, 200)


def render_frame(env, plans: dict[str, np.ndarray] | None = None, size: tuple[int, int] = SIZE) -> np.ndarray:
    """An RGB frame (H, W, 3) uint8 centred on the ego: road, traffic, routes, plans.

    :param plans: optional ``{agent_id: (n, >=2) planned positions [m]}`` drawn as dots.
    """
    import pygame
    from highway_env.road.graphics import RoadGraphics, WorldSurface

    surface = WorldSurface(size, 0, pygame.Surface(size))
    surface.scaling = getattr(env, "render_scale", 5.5)
    surface.centering_position = [0.5, 0.5]
    ego = env.vehicles.get("ego") if hasattr(env, "vehicles") else None
    centre = getattr(env, "render_centre", None)
    if centre is None:  # follow the ego
        centre = ego.position if ego is not None else np.zeros(2)
    surface.move_display_window_to(np.asarray(centre, dtype=float))
    road = env.world.road
    RoadGraphics.display(road, surface)
    for agent in env.possible_agents:
        route = env.routes.get(agent) if hasattr(env, "routes") else None
        if route is not None:
            pts = [surface.vec2pix(p) for p in route.xy[::8]]
            if len(pts) > 1:
                pygame.draw.lines(surface, ROUTE_COLOR, False, pts, 2)
    RoadGraphics.display_road_objects(road, surface, offscreen=True)
    RoadGraphics.display_traffic(road, surface, offscreen=True)
    for plan in (plans or {}).values():
        if plan is None:
            continue
        for p in np.asarray(plan)[:, :2]:
            pygame.draw.circle(surface, PLAN_COLOR, surface.vec2pix(p), 2)
    return np.ascontiguousarray(np.moveaxis(pygame.surfarray.array3d(surface), 0, 1), dtype=np.uint8)


class Window:
    """A live pygame window that shows frames (``render_mode="human"``)."""

    def __init__(self, title: str):
        import pygame

        pygame.display.init()
        pygame.display.set_caption(title)
        self._screen = None

    def show(self, frame: np.ndarray, fps: int) -> None:
        import pygame

        if self._screen is None:
            self._screen = pygame.display.set_mode((frame.shape[1], frame.shape[0]))
            self._clock = pygame.time.Clock()
        pygame.event.pump()  # keep the window responsive
        self._screen.blit(pygame.surfarray.make_surface(np.moveaxis(frame, 0, 1)), (0, 0))
        pygame.display.flip()
        self._clock.tick(fps)

    def close(self) -> None:
        import pygame

        pygame.display.quit()

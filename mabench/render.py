"""Offscreen rendering with highway-env's road and vehicle graphics, plus routes and plans.

highway-env's ``EnvViewer`` draws nothing when ``SDL_VIDEODRIVER=dummy`` (needed on a
headless machine), so mabench draws on a plain pygame surface with highway-env's
``WorldSurface``/``RoadGraphics``/``VehicleGraphics`` and adds each agent's route and, when
given, its planned trajectory.
"""
from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

SIZE = (600, 600)  #: [px]
SCALING = {"intersection": 5.5 * 1.3, "merge": 3.0}  #: [px/m]
ROUTE_COLOR = (255, 215, 0)
PLAN_COLOR = (255, 60, 200)


def render_frame(env, plans: dict[str, np.ndarray] | None = None, size: tuple[int, int] = SIZE) -> np.ndarray:
    """An RGB frame (H, W, 3) uint8 centred on the ego: road, traffic, routes, plans.

    :param plans: optional ``{agent_id: (n, >=2) planned positions [m]}`` drawn as dots.
    """
    import pygame
    from highway_env.road.graphics import RoadGraphics, WorldSurface

    surface = WorldSurface(size, 0, pygame.Surface(size))
    surface.scaling = SCALING.get(env.family, 5.5)
    surface.centering_position = [0.5, 0.5]
    ego = env.vehicles.get("ego") if hasattr(env, "vehicles") else None
    centre = ego.position if ego is not None else np.zeros(2)
    if env.family == "intersection":
        centre = np.array([0.0, 0.0])  # the junction, as in the paper's Fig. 4
    surface.move_display_window_to(centre)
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

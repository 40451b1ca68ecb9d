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
TEXT_COLOR = (20, 20, 20)
TEXT_BACKGROUND = (255, 255, 255)


def render_frame(
    env, plans: dict[str, np.ndarray | None] | None = None, size: tuple[int, int] = SIZE, labels: bool = True
) -> np.ndarray:
    """An RGB frame (H, W, 3) uint8 centred on the ego: road, traffic, routes, plans.

    :param plans: optional ``{agent_id: (n, >=2) planned positions [m]}`` drawn as dots.
    :param labels: write the scenario, the time and the ego's speed in the top-left corner, each
        controlled car's id beside it, and each finished agent's outcome.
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
    if labels:
        _draw_labels(env, surface)
    return np.ascontiguousarray(np.moveaxis(pygame.surfarray.array3d(surface), 0, 1), dtype=np.uint8)


def _draw_labels(env, surface) -> None:
    import pygame

    if not pygame.font.get_init():
        pygame.font.init()
    font = pygame.font.Font(None, 20)
    vehicles = getattr(env, "vehicles", {})
    outcomes = getattr(env, "outcomes", {})
    frequency = env.config.policy_frequency if hasattr(env, "config") else 1
    ego = vehicles.get("ego")
    lines = [f"{getattr(env, 'scenario_id', '')}  t = {getattr(env, 't', 0) / frequency:.1f} s"]
    if ego is not None:
        lines.append(f"ego {ego.speed:.1f} m/s" + (f"  {outcomes['ego']}" if "ego" in outcomes else ""))
    lines += [f"{a}: {o}" for a, o in outcomes.items() if a != "ego"]
    y = 4
    for line in lines:
        text = font.render(line, True, TEXT_COLOR, TEXT_BACKGROUND)
        surface.blit(text, (4, y))
        y += text.get_height() + 2
    if len(vehicles) > 1:  # which car is which agent
        small = pygame.font.Font(None, 16)
        on_road = {id(v) for v in env.world.road.vehicles}
        for agent, vehicle in vehicles.items():
            if id(vehicle) in on_road:  # a finished car has left the road
                x, y = surface.vec2pix(vehicle.position)
                surface.blit(small.render(agent, True, TEXT_COLOR, TEXT_BACKGROUND), (x + 8, y - 14))


class Window:
    """A live pygame window that shows frames (``render_mode="human"``)."""

    def __init__(self, title: str):
        import pygame

        pygame.display.init()
        pygame.display.set_caption(title)
        self._screen: pygame.Surface | None = None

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

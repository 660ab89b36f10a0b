"""Top-down drawing of a mobile manipulator, its set-point, path and feasibility margins.

:class:`Renderer` draws the dict of :meth:`MobileManipulatorEnv.render_state`
with pygame on an off-screen surface: ``"rgb_array"`` returns it as an
``(H, W, 3)`` uint8 array, ``"human"`` shows it in a window (headless machines
can set ``SDL_VIDEODRIVER=dummy``).  ``"rgb_array"`` never opens a display.

What is drawn:

* a 1 m grid (0.5 m when zoomed in), so the platform's motion shows;
* the path, if the state carries one (``"path"``, an ``(m, 2)`` array) [m];
* the set-point ``p*`` as a ring with a cross;
* the platform: chassis, both drive wheels on the axle through ``p_m`` and a
  heading arrow;
* the arm from the shared kinematic model (``robot.kinematics.frames``): links,
  prismatic sleeves, structure out to offset mounts, joints; a box-limited
  joint turns red while its own distance to its limit is below ``epsilon``;
* the end effector ``p_e``;
* a readout of time, ``||J^dagger||`` (red above ``rho``) and ``d(q, F^c)``
  (red below ``epsilon``).

The view is a function of the state alone (so a replay renders the same
frames): it frames the platform with the arm's reach and the set-point, never
narrower than :attr:`Renderer.MIN_VIEW_SPAN`.

Importing this module does not import pygame (about 0.3 s): the first
:class:`Renderer` does, so an env can check its image size (:func:`check_size`)
without it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from mobman.envs.robot import RobotDescription, check_integer, check_number

RENDER_MODES = ("rgb_array", "human")

#: Default image width and height [px].
DEFAULT_SIZE = 400
#: Smallest accepted image side [px] (the readout's font needs it).
MIN_SIZE = 64
#: Largest accepted image side [px] (an rgb_array frame of 4096 x 4096 is 48 MiB).
MAX_SIZE = 4096

pygame: Any = None  # the module, once the first Renderer has imported it


def check_size(label: str, value) -> int:
    """An image side [px]: an integer in ``[MIN_SIZE, MAX_SIZE]``; ``ValueError`` naming ``label`` otherwise."""
    return check_integer(label, value, MIN_SIZE, MAX_SIZE)


def _import_pygame() -> None:
    global pygame
    if pygame is None:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame as module

        pygame = module


Color = tuple[int, int, int]


class Renderer:
    """Draws render states of one robot.

    Parameters
    ----------
    robot:
        The robot description (geometry, limits).
    mode:
        ``"rgb_array"`` or ``"human"``.
    fps:
        Frame rate of the ``"human"`` window [1/s], > 0.
    width, height:
        Image size [px], integers in ``[MIN_SIZE, MAX_SIZE]``.
    """

    #: Default image width [px].
    WIDTH = DEFAULT_SIZE
    #: Default image height [px].
    HEIGHT = DEFAULT_SIZE
    #: Smallest accepted image side [px].
    MIN_SIZE = MIN_SIZE
    #: Largest accepted image side [px].
    MAX_SIZE = MAX_SIZE
    #: Narrowest world span shown across the shorter image side [m].
    MIN_VIEW_SPAN = 3.0
    #: Margin added around the framed points [m].
    VIEW_MARGIN = 0.4
    #: Drawn width of a link [m].
    LINK_WIDTH = 0.05
    #: Drawn radius of a joint [m].
    JOINT_RADIUS = 0.035
    #: Drawn radius of the set-point ring [m].
    GOAL_RADIUS = 0.08

    BACKGROUND: Color = (246, 245, 240)
    GRID: Color = (222, 221, 214)
    PATH: Color = (70, 110, 170)
    GOAL: Color = (200, 40, 40)
    CHASSIS: Color = (150, 170, 190)
    OUTLINE: Color = (45, 55, 70)
    WHEEL: Color = (35, 35, 35)
    LINK: Color = (70, 80, 95)
    SLEEVE: Color = (150, 155, 165)
    JOINT: Color = (60, 150, 90)
    JOINT_FREE: Color = (110, 130, 160)
    JOINT_CLOSE: Color = (215, 30, 30)
    END_EFFECTOR: Color = (240, 140, 20)
    TEXT: Color = (25, 25, 25)
    WARNING: Color = (200, 20, 20)

    def __init__(
        self,
        robot: RobotDescription,
        mode: str = "rgb_array",
        fps: float = 20,
        width: int = WIDTH,
        height: int = HEIGHT,
    ) -> None:
        if not isinstance(robot, RobotDescription):
            raise ValueError(f"robot must be a RobotDescription, got {robot!r}")
        if mode not in RENDER_MODES:
            raise ValueError(f"mode must be one of {RENDER_MODES}, got {mode!r}")
        check_number("fps", fps)
        width, height = check_size("width", width), check_size("height", height)
        _import_pygame()
        self.robot = robot
        self.mode = mode
        self.fps = float(fps)
        self.width, self.height = width, height
        feasible = robot.feasible_set
        self._lower = tuple(float(v) for v in feasible.lower)
        self._upper = tuple(float(v) for v in feasible.upper)
        platform = robot.platform
        self._frame_radius = robot.reach + math.hypot(platform.length, platform.width) / 2.0
        pygame.font.init()
        self._font = pygame.font.Font(None, max(14, height // 24))
        self._surface = pygame.Surface((width, height))
        self._window: pygame.Surface | None = None
        self._clock: pygame.time.Clock | None = None
        if mode == "human":
            pygame.display.init()
            try:
                self._window = pygame.display.set_mode((width, height))
            except pygame.error as error:
                raise ValueError(
                    f"render mode 'human' needs a display ({error}); use 'rgb_array' or set SDL_VIDEODRIVER=dummy"
                ) from error
            pygame.display.set_caption(f"mobman: {robot.name}")
            self._clock = pygame.time.Clock()

    # ----------------------------------------------------------------- API
    def render(self, state: Mapping[str, Any]) -> np.ndarray | None:
        """Draw one state.

        Parameters
        ----------
        state:
            ``base_pose`` (x, y, theta) [m, m, rad], ``q`` (n,), ``ee_pos`` (2,) [m],
            ``goal`` (2,) [m], ``jpinv_norm`` [1/m], ``joint_margin``, ``rho``,
            ``epsilon``, ``time`` [s]; optional ``path`` (m, 2) [m].

        Returns
        -------
        numpy.ndarray or None
            ``(height, width, 3)`` uint8 image in ``"rgb_array"`` mode, else ``None``.
        """
        if self._surface is None:
            raise ValueError("the renderer is closed")
        x, y, theta = (float(v) for v in state["base_pose"])
        q = [float(v) for v in state["q"]]
        if len(q) != self.robot.n:
            raise ValueError(f"state['q'] must have {self.robot.n} entries, got {len(q)}")
        goal = (float(state["goal"][0]), float(state["goal"][1]))
        ee = (float(state["ee_pos"][0]), float(state["ee_pos"][1]))
        values = (x, y, theta, *q, *goal, *ee)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"state must be finite, got base_pose={state['base_pose']}, q={q}, goal={goal}")
        epsilon = float(state.get("epsilon", 0.0))
        path = state.get("path")
        if path is not None:
            path = np.asarray(path, dtype=float)
            if path.ndim != 2 or path.shape[1] != 2:
                raise ValueError(f"state['path'] must have shape (m, 2), got {path.shape}")

        surface = self._surface
        self._set_view(x, y, goal)
        surface.fill(self.BACKGROUND)
        self._draw_grid(surface)
        if path is not None and len(path) >= 2:
            points = [self._pixel(px, py) for px, py in path[np.all(np.isfinite(path), axis=1)]]
            if len(points) >= 2:
                pygame.draw.lines(surface, self.PATH, False, points, 2)
        self._draw_goal(surface, goal)
        self._draw_platform(surface, x, y, theta)
        self._draw_arm(surface, x, y, theta, q, epsilon)
        pygame.draw.circle(surface, self.END_EFFECTOR, self._pixel(*ee), max(4, self._length(0.03)))
        self._draw_readout(surface, state, epsilon)

        if self.mode == "human":
            assert self._window is not None and self._clock is not None, "opened with the renderer in 'human' mode"
            self._window.blit(surface, (0, 0))
            pygame.event.pump()
            pygame.display.flip()
            self._clock.tick(self.fps)
            return None
        data = pygame.image.tobytes(surface, "RGB")
        return np.frombuffer(data, dtype=np.uint8).reshape(self.height, self.width, 3).copy()

    def close(self) -> None:
        """Close the window (``"human"``) and drop the surface."""
        if self._window is not None:
            pygame.display.quit()
            self._window = None
        self._surface = None

    # ------------------------------------------------------------- framing
    def _set_view(self, x: float, y: float, goal: tuple[float, float]) -> None:
        radius = self._frame_radius + self.VIEW_MARGIN
        left, right = min(x - radius, goal[0] - self.VIEW_MARGIN), max(x + radius, goal[0] + self.VIEW_MARGIN)
        bottom, top = min(y - radius, goal[1] - self.VIEW_MARGIN), max(y + radius, goal[1] + self.VIEW_MARGIN)
        self._center = (0.5 * (left + right), 0.5 * (bottom + top))
        span_x = max(right - left, self.MIN_VIEW_SPAN * self.width / min(self.width, self.height))
        span_y = max(top - bottom, self.MIN_VIEW_SPAN * self.height / min(self.width, self.height))
        self._scale = min(self.width / span_x, self.height / span_y)  # [px/m]

    def _pixel(self, wx: float, wy: float) -> tuple[int, int]:
        scale = self._scale
        return (
            int(round(0.5 * self.width + (wx - self._center[0]) * scale)),
            int(round(0.5 * self.height - (wy - self._center[1]) * scale)),
        )

    def _length(self, metres: float) -> int:
        return int(round(metres * self._scale))

    # ------------------------------------------------------------- drawing
    def _draw_grid(self, surface: pygame.Surface) -> None:
        half_x, half_y = 0.5 * self.width / self._scale, 0.5 * self.height / self._scale
        step = 0.5 if 2.0 * min(half_x, half_y) < 4.0 else 1.0
        cx, cy = self._center
        k = math.ceil((cx - half_x) / step)
        while k * step <= cx + half_x:
            px = self._pixel(k * step, cy)[0]
            pygame.draw.line(surface, self.GRID, (px, 0), (px, self.height))
            k += 1
        k = math.ceil((cy - half_y) / step)
        while k * step <= cy + half_y:
            py = self._pixel(cx, k * step)[1]
            pygame.draw.line(surface, self.GRID, (0, py), (self.width, py))
            k += 1

    def _draw_goal(self, surface: pygame.Surface, goal: tuple[float, float]) -> None:
        centre = self._pixel(*goal)
        radius = max(4, self._length(self.GOAL_RADIUS))
        pygame.draw.circle(surface, self.GOAL, centre, radius, 2)
        pygame.draw.line(surface, self.GOAL, (centre[0] - radius, centre[1]), (centre[0] + radius, centre[1]))
        pygame.draw.line(surface, self.GOAL, (centre[0], centre[1] - radius), (centre[0], centre[1] + radius))

    def _body_polygon(self, x: float, y: float, c: float, s: float, along: float, across: float, offset=(0.0, 0.0)):
        """Pixel corners of a rectangle ``along x across`` [m] centred at ``offset`` in the platform frame."""
        ox, oy = offset
        corners = []
        for a, b in ((along, across), (along, -across), (-along, -across), (-along, across)):
            bx, by = ox + 0.5 * a, oy + 0.5 * b
            corners.append(self._pixel(x + c * bx - s * by, y + s * bx + c * by))
        return corners

    def _draw_platform(self, surface: pygame.Surface, x: float, y: float, theta: float) -> None:
        platform = self.robot.platform
        c, s = math.cos(theta), math.sin(theta)
        chassis = self._body_polygon(x, y, c, s, platform.length, platform.width)
        pygame.draw.polygon(surface, self.CHASSIS, chassis)
        pygame.draw.polygon(surface, self.OUTLINE, chassis, 2)
        wheel_length, wheel_width = 2.0 * platform.wheel_radius, 0.4 * platform.wheel_radius
        for side in (1.0, -1.0):
            wheel = self._body_polygon(x, y, c, s, wheel_length, wheel_width, (0.0, side * 0.5 * platform.width))
            pygame.draw.polygon(surface, self.WHEEL, wheel)
        # heading arrow from p_m to the front of the chassis
        tip = 0.5 * platform.length
        head = 0.25 * platform.width
        arrow = [
            self._pixel(x + c * tip, y + s * tip),
            self._pixel(x + c * (tip - head) - s * 0.5 * head, y + s * (tip - head) + c * 0.5 * head),
            self._pixel(x + c * (tip - head) + s * 0.5 * head, y + s * (tip - head) - c * 0.5 * head),
        ]
        pygame.draw.line(surface, self.OUTLINE, self._pixel(x, y), arrow[0], 2)
        pygame.draw.polygon(surface, self.OUTLINE, arrow)
        pygame.draw.circle(surface, self.OUTLINE, self._pixel(x, y), 3)

    def _draw_arm(self, surface: pygame.Surface, x: float, y: float, theta: float, q: list[float], epsilon: float):
        kinematics = self.robot.kinematics
        origins, angles, ends = kinematics.frames(q, theta)
        jx, jy = kinematics.joint_position(x, y, theta)
        link_width = max(4, self._length(self.LINK_WIDTH))
        joints = self.robot.joints
        parents = kinematics.geometry.parent
        for i, joint in enumerate(joints):
            origin = (jx + origins[i][0], jy + origins[i][1])
            end = (jx + ends[i][0], jy + ends[i][1])
            parent = parents[i]
            if joint.mount is not None and parent >= 0:
                # structure of the parent link out to an offset mount
                parent_origin = self._pixel(jx + origins[parent][0], jy + origins[parent][1])
                pygame.draw.line(surface, self.LINK, parent_origin, self._pixel(*origin), max(2, link_width // 2))
            if joint.is_revolute:
                pygame.draw.line(surface, self.LINK, self._pixel(*origin), self._pixel(*end), link_width)
            else:
                c, s = math.cos(angles[i]), math.sin(angles[i])
                rod_start = (end[0] - joint.length * c, end[1] - joint.length * s)
                sleeve = max(joint.length, joint.upper if joint.upper is not None else 0.0)
                sleeve_end = (origin[0] + sleeve * c, origin[1] + sleeve * s)
                pygame.draw.line(surface, self.SLEEVE, self._pixel(*origin), self._pixel(*sleeve_end), link_width + 4)
                pygame.draw.line(surface, self.LINK, self._pixel(*rod_start), self._pixel(*end), link_width)
        joint_radius = max(5, self._length(self.JOINT_RADIUS))
        for i in range(len(joints)):
            origin = self._pixel(jx + origins[i][0], jy + origins[i][1])
            lower, upper = self._lower[i], self._upper[i]
            if math.isfinite(lower) or math.isfinite(upper):
                slack = min(q[i] - lower, upper - q[i])
                color = self.JOINT_CLOSE if slack < epsilon else self.JOINT
            else:
                color = self.JOINT_FREE
            pygame.draw.circle(surface, color, origin, joint_radius)
            pygame.draw.circle(surface, self.OUTLINE, origin, joint_radius, 1)

    def _draw_readout(self, surface: pygame.Surface, state: Mapping[str, Any], epsilon: float) -> None:
        font = self._font
        lines: list[tuple[str, Color]] = [(f"t {float(state.get('time', 0.0)):6.2f} s", self.TEXT)]
        if "jpinv_norm" in state:
            jpinv = float(state["jpinv_norm"])
            rho = float(state.get("rho", math.inf))
            lines.append((f"|J+| {jpinv:6.2f}  (rho {rho:g})", self.WARNING if jpinv > rho else self.TEXT))
        if "joint_margin" in state:
            margin = float(state["joint_margin"])
            lines.append(
                (f"d(q,F^c) {margin:6.3f}  (eps {epsilon:g})", self.WARNING if margin < epsilon else self.TEXT)
            )
        top = 4
        for text, color in lines:
            image = font.render(text, True, color)
            surface.blit(image, (6, top))
            top += image.get_height() + 1

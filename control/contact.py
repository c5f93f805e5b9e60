"""Hull-wall contact for the closed-loop simulation (functional core).

The 3-DOF model has no walls of its own: a boat that misses the berth would sail through
the dock's back wall or out of the pool. Here the hull is a rectangle (boat.yaml's length
and beam, centred on base_link) and the walls are the pool's inside faces plus solid
axis-aligned boxes (the two dock blocks either side of the berth slot, fingers included).

`resolve_wall_contact` runs after each integration step:

1. find the contacts: hull outline points inside a wall, and wall corners (the finger
   tips) inside the hull, each with the unit normal that points out of the wall;
2. remove the velocity into the wall at every contact with a rigid-body impulse (fully
   inelastic: no bounce) and Coulomb friction along the wall, applied at the cg with the
   model's mass and yaw inertia, so a glancing hit also turns the boat as a real one does;
3. translate the hull out of the walls, deepest contact first.

A state whose hull touches nothing comes back unchanged (the same array), so runs that
never reach a wall are bit-identical with or without walls.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from control.boat import BoatConfig
from control.dynamics import base_to_cg, cg_to_base
from control.errors import ControlError
from planning.world import WorldConfig
from tags.types import FloatArray

__all__ = [
    "DEFAULT_WALL_FRICTION",
    "ContactPoint",
    "WallBox",
    "Walls",
    "find_contacts",
    "hull_outline_m",
    "resolve_wall_contact",
    "walls_from_world",
]

DEFAULT_WALL_FRICTION = 0.2
"""Coulomb friction coefficient of a fendered hull sliding along a pool or dock wall."""

_OUTLINE_SPACING_M = 0.04
"""Largest gap between hull outline probe points: finer than the 5 cm dock fingers."""
_MAX_PUSH_ITERATIONS = 6
_IMPULSE_PASSES = 12


@dataclass(frozen=True)
class WallBox:
    """A solid axis-aligned block in map (the water inside it is not navigable), m."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float


@dataclass(frozen=True)
class Walls:
    """Everything the hull can hit: the pool's inside faces and solid blocks in it.

    Attributes:
        x_min_m, x_max_m, y_min_m, y_max_m: the pool's inside wall faces in map, m.
        boxes: solid blocks (the dock), map, m.
        friction: Coulomb coefficient along a wall (0: frictionless sliding).
    """

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    boxes: tuple[WallBox, ...] = ()
    friction: float = DEFAULT_WALL_FRICTION

    def __post_init__(self) -> None:
        if not (self.x_min_m < self.x_max_m and self.y_min_m < self.y_max_m):
            raise ControlError("the pool walls must enclose an area")
        if not self.friction >= 0.0:
            raise ControlError(f"wall friction must be >= 0, got {self.friction}")


@dataclass(frozen=True)
class ContactPoint:
    """One hull-wall contact.

    Attributes:
        point_m: the contact point in map (x, y), m.
        normal: unit normal out of the wall into the water (the way the hull must move).
        depth_m: how far the hull is inside the wall along `normal`, m (>= 0).
    """

    point_m: tuple[float, float]
    normal: tuple[float, float]
    depth_m: float


def walls_from_world(world: WorldConfig, friction: float = DEFAULT_WALL_FRICTION) -> Walls:
    """Return the pool walls and the dock's two blocks of a world.

    The dock is solid for back_x <= x <= back_x + finger_length and half_width <= |y| <=
    face_half_width (the fingers are the inner part of those blocks); the berth slot
    between them ends at the pool wall x = back_x, as tools/sim/scene.py builds it.

    Args:
        world: pool bounds and dock geometry.
        friction: Coulomb coefficient along the walls.
    """
    pool, dock = world.pool, world.dock
    front = dock.back_x_m + dock.finger_length_m
    boxes = (WallBox(dock.back_x_m, front, dock.half_width_m, dock.face_half_width_m),
             WallBox(dock.back_x_m, front, -dock.face_half_width_m, -dock.half_width_m))
    return Walls(pool.x_min_m, pool.x_max_m, pool.y_min_m, pool.y_max_m, boxes, friction)


def hull_outline_m(x_m: float, y_m: float, heading_rad: float, length_m: float,
                   beam_m: float) -> FloatArray:
    """Return probe points along the hull rectangle's outline in map, (N, 2), m.

    Args:
        x_m, y_m, heading_rad: base_link pose in map (the hull is centred on it).
        length_m, beam_m: hull size, m.
    """
    body = _outline_body(length_m, beam_m)
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    # p_map = p_base + R(psi) p_body
    out: FloatArray = body @ np.array([[c, s], [-s, c]]) + np.array([x_m, y_m])
    return out


@functools.lru_cache(maxsize=8)
def _outline_body(length_m: float, beam_m: float) -> FloatArray:
    """Probe points along the hull outline in the body frame (cached: the hull is fixed)."""
    half_l, half_b = 0.5 * length_m, 0.5 * beam_m
    corners = np.array([[half_l, half_b], [-half_l, half_b], [-half_l, -half_b],
                        [half_l, -half_b]])
    points = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0)):
        count = max(1, math.ceil(float(np.linalg.norm(b - a)) / _OUTLINE_SPACING_M))
        fractions = np.arange(count)[:, None] / count
        points.append(a + fractions * (b - a))
    body: FloatArray = np.concatenate(points)
    body.setflags(write=False)
    return body


def find_contacts(x_m: float, y_m: float, heading_rad: float, length_m: float,
                  beam_m: float, walls: Walls) -> list[ContactPoint]:
    """Return every hull-wall contact of a hull pose (empty when the hull is clear).

    Args:
        x_m, y_m, heading_rad: base_link pose in map (hull centred on it).
        length_m, beam_m: hull size, m.
        walls: the pool and its solid blocks.
    """
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    half_l, half_b = 0.5 * length_m, 0.5 * beam_m
    # Cheap rejection: most steps are far from every wall. The hull rectangle's own
    # axis-aligned extent (not its circumscribed circle) keeps a boat lying in the slot
    # between the dock's blocks from probing its outline every step; any outline point
    # in a block, and any block corner inside the hull, lies inside this extent.
    reach_x = half_l * abs(c) + half_b * abs(s)
    reach_y = half_l * abs(s) + half_b * abs(c)
    near_pool = (x_m - reach_x < walls.x_min_m or x_m + reach_x > walls.x_max_m
                 or y_m - reach_y < walls.y_min_m or y_m + reach_y > walls.y_max_m)
    near_boxes = [box for box in walls.boxes
                  if box.x_min_m - reach_x <= x_m <= box.x_max_m + reach_x
                  and box.y_min_m - reach_y <= y_m <= box.y_max_m + reach_y]
    if not near_pool and not near_boxes:
        return []
    outline = hull_outline_m(x_m, y_m, heading_rad, length_m, beam_m)
    contacts: list[ContactPoint] = []
    if near_pool:
        for px, py in outline:
            for depth, normal in ((walls.x_min_m - px, (1.0, 0.0)),
                                  (px - walls.x_max_m, (-1.0, 0.0)),
                                  (walls.y_min_m - py, (0.0, 1.0)),
                                  (py - walls.y_max_m, (0.0, -1.0))):
                if depth > 0.0:
                    contacts.append(ContactPoint((float(px), float(py)), normal, float(depth)))
    for box in near_boxes:
        for px, py in outline:
            if box.x_min_m < px < box.x_max_m and box.y_min_m < py < box.y_max_m:
                # Out through the nearest face of the block.
                depth, normal = min(((px - box.x_min_m, (-1.0, 0.0)),
                                     (box.x_max_m - px, (1.0, 0.0)),
                                     (py - box.y_min_m, (0.0, -1.0)),
                                     (box.y_max_m - py, (0.0, 1.0))), key=lambda e: e[0])
                contacts.append(ContactPoint((float(px), float(py)), normal, float(depth)))
        # A block corner (a finger tip) can poke into the hull between probe points.
        for cx, cy in ((box.x_min_m, box.y_min_m), (box.x_min_m, box.y_max_m),
                       (box.x_max_m, box.y_min_m), (box.x_max_m, box.y_max_m)):
            dx, dy = cx - x_m, cy - y_m
            # Corner in the hull's body frame: R(psi)^T (p - p_base).
            bx, by = c * dx + s * dy, -s * dx + c * dy
            if abs(bx) < half_l and abs(by) < half_b:
                depth, (nbx, nby) = min(((half_l - bx, (-1.0, 0.0)),
                                         (half_l + bx, (1.0, 0.0)),
                                         (half_b - by, (0.0, -1.0)),
                                         (half_b + by, (0.0, 1.0))), key=lambda e: e[0])
                # The hull moves away from the corner: opposite its nearest edge's normal.
                normal = (c * nbx - s * nby, s * nbx + c * nby)
                contacts.append(ContactPoint((cx, cy), normal, float(depth)))
    return contacts


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def resolve_wall_contact(state6_cg: FloatArray, boat: BoatConfig, walls: Walls
                         ) -> tuple[FloatArray, bool]:
    """Stop the hull at the walls: remove velocity into them and push it back out.

    Args:
        state6_cg: (x_m, y_m, psi_rad, u_mps, v_mps, r_radps) of the cg: pose in map, FLU
            body velocities over ground (as `control.dynamics.step` returns it).
        boat: mass, yaw inertia, hull length and beam, cg offset.
        walls: the pool and its solid blocks.

    Returns:
        (the state after contact, whether the hull touched a wall). Without contact the
        input array itself is returned, untouched.
    """
    base = cg_to_base(state6_cg, boat)
    x, y, psi = float(base[0]), float(base[1]), float(base[2])
    contacts = find_contacts(x, y, psi, boat.length_m, boat.beam_m, walls)
    if not contacts:
        return state6_cg, False
    m, izz = boat.mass_kg, boat.izz_kgm2
    cg_x, cg_y, _, u, v, r = (float(value) for value in state6_cg)
    c, s = math.cos(psi), math.sin(psi)
    vx, vy = c * u - s * v, s * u + c * v
    # Projected Gauss-Seidel over the contacts: each keeps its accumulated impulse, which
    # may shrink but never pull (j >= 0), so several points on one edge share the load
    # instead of each stopping the hull on its own and making it bounce off.
    normal_sum = [0.0] * len(contacts)
    tangent_sum = [0.0] * len(contacts)
    for _ in range(_IMPULSE_PASSES):
        for index, contact in enumerate(contacts):
            nx, ny = contact.normal
            tx, ty = -ny, nx
            rx, ry = contact.point_m[0] - cg_x, contact.point_m[1] - cg_y
            rn, rt = _cross(rx, ry, nx, ny), _cross(rx, ry, tx, ty)
            # Velocity of the contact point: v_cg + omega x r.
            px, py = vx - r * ry, vy + r * rx
            # Inelastic normal impulse: dj = -v_n / (1/m + (r x n)^2 / I), total >= 0.
            total = max(0.0, normal_sum[index]
                        - (px * nx + py * ny) / (1.0 / m + rn * rn / izz))
            j_normal, normal_sum[index] = total - normal_sum[index], total
            vx += j_normal * nx / m
            vy += j_normal * ny / m
            r += rn * j_normal / izz
            px, py = vx - r * ry, vy + r * rx
            # Friction that would stop the sliding, capped by Coulomb's law.
            limit = walls.friction * normal_sum[index]
            total = max(-limit, min(limit, tangent_sum[index]
                                    - (px * tx + py * ty) / (1.0 / m + rt * rt / izz)))
            j_tangent, tangent_sum[index] = total - tangent_sum[index], total
            vx += j_tangent * tx / m
            vy += j_tangent * ty / m
            r += rt * j_tangent / izz
    # Translate out of the walls, deepest first; rotation is left to the impulses.
    for _ in range(_MAX_PUSH_ITERATIONS):
        deepest = max(contacts, key=lambda contact: contact.depth_m)
        x += deepest.depth_m * deepest.normal[0]
        y += deepest.depth_m * deepest.normal[1]
        contacts = find_contacts(x, y, psi, boat.length_m, boat.beam_m, walls)
        if not contacts:
            break
    out_base = np.array([x, y, psi, c * vx + s * vy, -s * vx + c * vy, r])
    # The velocities above are the cg's; base_to_cg only moves the pose back to the cg.
    out = base_to_cg(np.array([x, y, psi, 0.0, 0.0, 0.0]), boat)
    out[3:] = out_base[3:]
    return out, True

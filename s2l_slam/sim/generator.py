"""Procedural office-like worlds for training: rooms off a corridor, deterministic by seed.

Each world is a corridor (or a wide hall) with rooms on both sides. Rooms vary in width and
depth; their far walls are flat, angled or curved; each has a doorway onto the corridor;
furniture blocks stand in the rooms, columns in wide corridors, halls and large rooms; the whole
building is rotated by a random angle. The route starts at one end of the corridor, visits some
rooms on the way out and others on the way back. The shipped evaluation worlds are hand-made, never produced here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2l_slam.sim.geometry import arc_points, circle_polygon, polygon_segments, polyline_segments, rotation
from s2l_slam.sim.world import SmokeRegion, World, check_route

_ATTEMPTS = 50  # layouts tried per seed before giving up (a rejected one almost never happens)


@dataclass(frozen=True)
class GeneratorConfig:
    """Ranges the generator draws from (metres unless stated)."""

    corridor_length: tuple[float, float] = (10.0, 26.0)
    corridor_width: tuple[float, float] = (1.6, 3.0)
    hall_probability: float = 0.25  # the corridor is a wide hall with two rows of columns
    hall_width: tuple[float, float] = (4.0, 8.0)
    room_width: tuple[float, float] = (2.8, 6.5)
    room_depth: tuple[float, float] = (3.0, 7.0)
    door_width: tuple[float, float] = (0.8, 1.4)
    angled_wall_probability: float = 0.25  # a room's far wall is tilted
    curved_wall_probability: float = 0.15  # a room's far wall is an arc bulging outward
    blocks_per_room: tuple[int, int] = (0, 3)
    room_columns_probability: float = 0.5  # a room at least 5 m x 5 m gets a grid of columns
    smoke_probability: float = 0.5  # one room is filled with smoke
    smoke_sigma: tuple[float, float] = (0.05, 3.0)  # extinction coefficient (1/m), log-uniform


@dataclass
class _Room:
    x0: float
    x1: float
    far0: float  # depth of the far wall above the corridor wall at x0
    far1: float  # ... and at x1
    curved: bool
    door_x: float
    door_width: float

    @property
    def clear_depth(self) -> float:
        """Depth every point of the room's width has at least."""
        return min(self.far0, self.far1)


def generate_world(
    seed: int, config: GeneratorConfig = GeneratorConfig(), smoke: bool | None = None
) -> World:
    """A random office-like world, the same for the same seed and config.

    `smoke` forces a smoke room on (True) or off (False); None draws it with
    config.smoke_probability.
    """
    rng = np.random.default_rng(seed)
    for _ in range(_ATTEMPTS):
        world = _layout(rng, config, smoke, f"generated-{seed}")
        try:
            check_route(world, world.name)
        except ValueError:
            continue
        return world
    raise RuntimeError(f"generate_world: no valid layout for seed {seed} after {_ATTEMPTS} attempts")


def _layout(rng: np.random.Generator, cfg: GeneratorConfig, smoke: bool | None, name: str) -> World:
    length = rng.uniform(*cfg.corridor_length)
    hall = rng.random() < cfg.hall_probability
    width = rng.uniform(*(cfg.hall_width if hall else cfg.corridor_width))
    half = width / 2.0
    segments: list[np.ndarray] = []
    sides = {}
    for sign in (1.0, -1.0):  # north side, then south side (mirrored)
        rooms = _rooms_along(rng, cfg, length)
        sides[sign] = rooms
        segments += [_mirror(s, sign) for s in _side_walls(rooms, half, length)]
        for room in rooms:
            segments += [_mirror(polygon_segments(b), sign) for b in _furniture(rng, cfg, room, half)]
    # Walls closing the corridor's ends.
    for x, end in ((0.0, 0), (length, -1)):
        north, south = sides[1.0][end], sides[-1.0][end]
        top = north.far0 if end == 0 else north.far1
        bottom = south.far0 if end == 0 else south.far1
        segments.append(polyline_segments(np.array([[x, -half - bottom], [x, half + top]])))
    segments += _corridor_columns(rng, sides, length, half)

    waypoints = []
    for sign, order in ((1.0, 1), (-1.0, -1)):
        visited = [r for r in sides[sign][::order] if rng.random() < 0.5]
        for room in visited:
            inside = half + 0.6 * room.clear_depth
            waypoints += [(room.door_x, 0.0), (room.door_x, sign * inside), (room.door_x, 0.0)]
        waypoints.append((length - 0.8, 0.0) if sign > 0 else (0.8, 0.0))
    start = np.array([0.8, 0.0])

    smoke_regions = []
    if smoke if smoke is not None else rng.random() < cfg.smoke_probability:
        sign = rng.choice([-1.0, 1.0])
        room = sides[sign][rng.integers(len(sides[sign]))]
        far = half + room.clear_depth
        box = np.array([[room.x0, half], [room.x1, half], [room.x1, far], [room.x0, far]])
        sigma = math.exp(rng.uniform(*np.log(cfg.smoke_sigma)))
        smoke_regions.append(SmokeRegion(_mirror_points(box, sign), sigma))

    # Rotate the whole building so that walls take every orientation.
    turn = rng.uniform(-math.pi, math.pi)
    rot = rotation(turn)
    all_segments = np.vstack(segments)
    rotated = np.hstack([all_segments[:, :2] @ rot.T, all_segments[:, 2:] @ rot.T])
    return World(
        name=name,
        segments=rotated,
        start=(*(float(v) for v in rot @ start), float(turn)),
        waypoints=np.array(waypoints) @ rot.T,
        laps=1,
        smoke=[SmokeRegion(r.polygon @ rot.T, r.sigma) for r in smoke_regions],
    )


def _corridor_columns(rng: np.random.Generator, sides: dict, length: float, half: float) -> list[np.ndarray]:
    """Round columns: one row beside the centre line of a wide corridor, or a row on each side
    of a hall, halfway to its walls; clear of the centre line (the route) and of the doorways."""
    if half < 1.2:
        return []
    rows = [rng.choice([-1.0, 1.0]) * (half - 0.45)] if half < 2.0 else [half / 2.0, -half / 2.0]
    columns = []
    for y in rows:
        doors = np.array([room.door_x for room in sides[math.copysign(1.0, y)]])
        radius = rng.uniform(0.12, 0.22) if half < 2.0 else rng.uniform(0.15, 0.35)
        for x in np.arange(rng.uniform(2.0, 4.0), length - 1.0, rng.uniform(3.0, 5.0)):
            if np.min(np.abs(doors - x)) >= 1.2:
                columns.append(polygon_segments(circle_polygon((x, y), radius)))
    return columns


def _rooms_along(rng: np.random.Generator, cfg: GeneratorConfig, length: float) -> list[_Room]:
    """Rooms side by side along the corridor from x = 0 to x = length."""
    edges = [0.0]
    while length - edges[-1] > cfg.room_width[1]:
        edges.append(edges[-1] + rng.uniform(*cfg.room_width))
    if length - edges[-1] < cfg.room_width[0] and len(edges) > 1:
        edges.pop()  # merge a too-narrow remainder into the last room
    edges.append(length)
    rooms = []
    for x0, x1 in zip(edges[:-1], edges[1:]):
        depth = rng.uniform(*cfg.room_depth)
        far0 = far1 = depth
        curved = False
        style = rng.random()
        if style < cfg.angled_wall_probability:
            far1 = max(cfg.room_depth[0], depth + rng.uniform(-1.5, 1.5))
        elif style < cfg.angled_wall_probability + cfg.curved_wall_probability:
            curved = True
        door_width = rng.uniform(*cfg.door_width)
        margin = 0.3 + door_width / 2.0
        rooms.append(_Room(x0, x1, far0, far1, curved, rng.uniform(x0 + margin, x1 - margin), door_width))
    return rooms


def _side_walls(rooms: list[_Room], half: float, length: float) -> list[np.ndarray]:
    """Segments of one side (north, y > 0): the corridor wall with doorways, the rooms' far
    walls and the partitions between rooms."""
    out = []
    x = 0.0
    for room in rooms:
        out.append(polyline_segments(np.array([[x, half], [room.door_x - room.door_width / 2, half]])))
        x = room.door_x + room.door_width / 2
    out.append(polyline_segments(np.array([[x, half], [length, half]])))
    for room in rooms:
        a, b = np.array([room.x0, half + room.far0]), np.array([room.x1, half + room.far1])
        if room.curved:
            # An arc through both corners bulging outward by a sagitta of ~15% of the width.
            chord = room.x1 - room.x0
            sagitta = 0.15 * chord
            radius = (chord**2 / 4 + sagitta**2) / (2 * sagitta)
            centre = (a + b) / 2 - np.array([0.0, radius - sagitta])
            half_angle = math.asin(chord / (2 * radius))
            pts = arc_points(centre, radius, math.pi / 2 + half_angle, math.pi / 2 - half_angle)
            out.append(polyline_segments(pts))
        else:
            out.append(polyline_segments(np.array([a, b])))
    for left, right in zip(rooms[:-1], rooms[1:]):
        top = half + max(left.far1, right.far0)
        out.append(polyline_segments(np.array([[left.x1, half], [left.x1, top]])))
    return out


def _furniture(rng: np.random.Generator, cfg: GeneratorConfig, room: _Room, half: float) -> list[np.ndarray]:
    """Outlines of the obstacles in a room: a grid of columns in some large rooms, rectangular
    blocks (desks, cabinets); all clear of the path from the door to the room's waypoint and of
    each other."""
    blocks = []
    boxes = []  # axis-aligned bounds of placed obstacles, for the overlap test
    inner = (room.x0 + 0.1, half + 0.1, room.x1 - 0.1, half + room.clear_depth - 0.1)
    path = (room.door_x - 0.8, half - 1.0, room.door_x + 0.8, half + 0.6 * room.clear_depth + 0.7)
    large = room.x1 - room.x0 >= 5.0 and room.clear_depth >= 5.0
    if large and rng.random() < cfg.room_columns_probability:
        spacing, radius = rng.uniform(1.8, 3.0), rng.uniform(0.15, 0.35)
        sides = rng.choice([4, 12])  # square or round
        for x in np.arange(room.x0 + spacing / 2, room.x1 - spacing / 3, spacing):
            for y in np.arange(half + spacing / 2, half + room.clear_depth - spacing / 3, spacing):
                box = (x - radius, y - radius, x + radius, y + radius)
                if not _overlaps(box, path, gap=0.2):
                    boxes.append(box)
                    blocks.append(circle_polygon((x, y), radius * (1.0 if sides > 4 else 0.8), sides))
    for _ in range(rng.integers(cfg.blocks_per_room[0], cfg.blocks_per_room[1] + 1)):
        size = np.array([rng.uniform(0.5, 2.0), rng.uniform(0.4, 1.0)])
        angle = rng.choice([0.0, math.pi / 2, rng.uniform(-0.5, 0.5)])
        corners = (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * size / 2) @ rotation(angle).T
        extent = corners.max(axis=0)
        if inner[2] - inner[0] <= 2 * extent[0] or inner[3] - inner[1] <= 2 * extent[1]:
            continue
        centre = rng.uniform(np.array(inner[:2]) + extent, np.array(inner[2:]) - extent)
        box = (*(centre - extent), *(centre + extent))
        if _overlaps(box, path) or any(_overlaps(box, b, gap=0.3) for b in boxes):
            continue
        boxes.append(box)
        blocks.append(centre + corners)
    return blocks


def _overlaps(a, b, gap: float = 0.0) -> bool:
    return a[0] < b[2] + gap and b[0] < a[2] + gap and a[1] < b[3] + gap and b[1] < a[3] + gap


def _mirror(segments: np.ndarray, sign: float) -> np.ndarray:
    return segments * np.array([1.0, sign, 1.0, sign])


def _mirror_points(points: np.ndarray, sign: float) -> np.ndarray:
    return points * np.array([1.0, sign])

"""Worlds: wall geometry, smoke regions and the robot's route, loaded from hand-written YAML.

World file schema (metres, degrees; every list of points is a list of [x, y] pairs):

    name: office                  # optional, defaults to the file's stem
    laps: 3                       # optional, times the robot drives the waypoint loop (default 1)
    start: {x: 2.0, y: 7.5, heading_deg: 0.0}
    walls:                        # open polylines; repeat the first point to close one
      - [[0, 0], [20, 0], [20, 15]]
    blocks:                       # optional closed polygons: furniture, square columns
      - [[3, 3], [4, 3], [4, 3.6], [3, 3.6]]
    columns:                      # optional round columns (drawn as 12-sided polygons)
      - {centre: [10, 7.5], radius: 0.2}
    arcs:                         # optional curved walls, counter-clockwise from from_deg to to_deg
      - {centre: [5, 5], radius: 3.0, from_deg: 0, to_deg: 90}
    smoke:                        # optional smoke regions: polygon + extinction coefficient (1/m)
      - {polygon: [[6, 0], [14, 0], [14, 6.5], [6, 6.5]], sigma: 2.0}
    waypoints:                    # the route, a closed loop (the last point leads back to the first)
      - [2, 7.5]
      - [8, 7.5]

Everything is flattened to wall segments; the waypoint loop must not cross a wall.
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass, field, replace
from importlib.resources import files
from pathlib import Path

import numpy as np
import yaml

from s2l_slam.sim.geometry import (
    arc_points,
    circle_polygon,
    point_segment_distance,
    polygon_crosses_itself,
    points_in_polygon,
    polygon_segments,
    polyline_segments,
    ray_cast,
    ray_hits,
)

_KEYS = {"name", "laps", "start", "walls", "blocks", "columns", "arcs", "smoke", "waypoints"}


ENCLOSURE_RAYS = 36
"""Directions from the start in which check_route looks for walls around it."""
YAML12_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")
"""A number in exponent notation, as YAML 1.2 reads it (PyYAML's YAML 1.1 wants a dot and a sign)."""


@dataclass(frozen=True, eq=False)  # arrays inside: compare worlds with world_hash
class SmokeRegion:
    """A region filled with smoke of uniform density."""

    polygon: np.ndarray  # (M, 2) vertices, metres, world frame
    sigma: float  # extinction coefficient, 1/m (visibility is about 3 / sigma)


@dataclass(frozen=True, eq=False)
class World:
    """Everything the simulator needs to know about one environment."""

    name: str
    segments: np.ndarray  # (N, 4) float64 wall segments [x1, y1, x2, y2], world frame
    start: tuple[float, float, float]  # (x, y, theta): the robot's start pose, theta in radians
    waypoints: np.ndarray  # (W, 2) the route, a closed loop
    laps: int = 1
    smoke: list[SmokeRegion] = field(default_factory=list)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the walls."""
        pts = self.segments.reshape(-1, 2)
        (xmin, ymin), (xmax, ymax) = pts.min(axis=0), pts.max(axis=0)
        return float(xmin), float(ymin), float(xmax), float(ymax)

    def smoke_density(self, points: np.ndarray) -> np.ndarray:
        """Extinction coefficient (1/m) at each of `points` (P, 2); overlapping regions add up."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        sigma = np.zeros(len(p))
        for region in self.smoke:
            sigma += region.sigma * points_in_polygon(p, region.polygon)
        return sigma

    def smoke_along_rays(self, origin, angles, step: float, count: int) -> np.ndarray:
        """Extinction coefficient (K, count) at ranges (i + 0.5) * step along rays from `origin`
        at `angles` (K,): exact region boundaries from ray/edge crossings, no point tests."""
        theta = np.asarray(angles, dtype=np.float64).reshape(-1)
        sigma = np.zeros((len(theta), count))
        for region in self.smoke:
            crossings = ray_hits(polygon_segments(region.polygon), origin, theta)  # (K, M)
            # Sample i lies beyond a crossing at t when (i + 0.5) * step > t.
            first_beyond = np.floor(crossings / step + 0.5)
            rays, _ = np.nonzero(first_beyond < count)
            flat = rays * count + first_beyond[first_beyond < count].astype(np.int64)
            flips = np.bincount(flat, minlength=len(theta) * count).reshape(len(theta), count) % 2 == 1
            inside = np.logical_xor.accumulate(flips, axis=1)  # parity of the crossings so far
            if points_in_polygon(np.reshape(origin, (1, 2)), region.polygon)[0]:
                inside = ~inside
            sigma += region.sigma * inside
        return sigma

    def with_smoke_sigma(self, sigma: float) -> World:
        """The same world with every smoke region set to extinction coefficient `sigma`."""
        return replace(self, smoke=[SmokeRegion(r.polygon, float(sigma)) for r in self.smoke])


def default_world_path() -> Path:
    """The shipped, hand-made office world."""
    return Path(str(files("s2l_slam") / "data" / "worlds" / "office.yaml"))


def world_hash(world: World) -> str:
    """Stable sha256 of the world's geometry (walls and smoke), independent of its name and route."""
    h = hashlib.sha256()
    h.update(np.round(world.segments, 9).astype("<f8").tobytes())
    for region in world.smoke:
        h.update(np.round(region.polygon, 9).astype("<f8").tobytes())
        h.update(np.float64(round(region.sigma, 9)).astype("<f8").tobytes())
    return h.hexdigest()


def load_world(path: str | Path) -> World:
    """Read and validate a world YAML file; a malformed file raises ValueError naming the field."""
    path = Path(path)
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_UniqueKeyLoader)
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f":{mark.line + 1}:{mark.column + 1}" if mark else ""
        raise ValueError(f"{path}{where}: not valid YAML: {err.problem or err.context}") from None
    except yaml.reader.ReaderError as err:
        raise ValueError(f"{path}: not valid YAML: {err.reason} (character {err.position})") from None
    except (yaml.YAMLError, ValueError) as err:  # ValueError: bad UTF-8, an integer of over 4300 digits
        raise ValueError(f"{path}: not valid YAML: {err}") from None
    return world_from_dict(data, source=str(path), default_name=path.stem)


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.safe_load, but a key given twice in one mapping is an error (PyYAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        self.flatten_mapping(node)  # merge keys (<<: *anchor) first, as SafeLoader does
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if isinstance(key, str):
                if key in seen:
                    raise yaml.constructor.ConstructorError(None, None, f"{key!r} is given twice", key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep)


def world_from_dict(data, source: str = "<world>", default_name: str = "world") -> World:
    """Build a World from parsed YAML (see the module docstring for the schema)."""
    p = _Parser(source)
    if not isinstance(data, dict):
        p.fail("(top level)", "must be a mapping of the world's fields")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        p.fail(unknown[0], f"unknown field (expected some of {sorted(_KEYS)})")
    for key in ("start", "walls", "waypoints"):
        if key not in data:
            p.fail(key, "is required")

    walls = p.list(data["walls"], "walls")
    if not walls:
        p.fail("walls", "needs at least one wall")
    segments = [polyline_segments(p.points(w, f"walls[{i}]", 2)) for i, w in enumerate(walls)]
    for i, b in enumerate(p.list(data.get("blocks", []), "blocks")):
        block = p.points(b, f"blocks[{i}]", 3)
        if polygon_crosses_itself(block):
            p.fail(f"blocks[{i}]", "crosses itself (list its corners in order around it)")
        segments.append(polygon_segments(block))
    for i, c in enumerate(p.list(data.get("columns", []), "columns")):
        where = f"columns[{i}]"
        p.keys(c, where, {"centre", "radius"})
        centre = p.point(c["centre"], f"{where}.centre")
        segments.append(polygon_segments(circle_polygon(centre, p.positive(c["radius"], f"{where}.radius"))))
    for i, a in enumerate(p.list(data.get("arcs", []), "arcs")):
        where = f"arcs[{i}]"
        p.keys(a, where, {"centre", "radius", "from_deg", "to_deg"})
        start, end = p.number(a["from_deg"], f"{where}.from_deg"), p.number(a["to_deg"], f"{where}.to_deg")
        if not start < end <= start + 360.0:
            p.fail(f"{where}.to_deg", f"must lie within a turn counter-clockwise of from_deg {start:g}, got {end:g} "
                   f"(an arc through 0 deg ends past 360: from 270 to 360, not to 0)")
        pts = arc_points(
            p.point(a["centre"], f"{where}.centre"),
            p.positive(a["radius"], f"{where}.radius"),
            math.radians(start),
            math.radians(end),
        )
        segments.append(polyline_segments(pts))
    smoke = []
    for i, s in enumerate(p.list(data.get("smoke", []), "smoke")):
        where = f"smoke[{i}]"
        p.keys(s, where, {"polygon", "sigma"})
        sigma = p.number(s["sigma"], f"{where}.sigma")
        if sigma < 0.0:
            p.fail(f"{where}.sigma", f"must be >= 0 (1/m), got {sigma}")
        polygon = p.points(s["polygon"], f"{where}.polygon", 3)
        if polygon_crosses_itself(polygon):
            p.fail(f"{where}.polygon", "crosses itself (list its corners in order around it)")
        smoke.append(SmokeRegion(polygon, sigma))

    start = data["start"]
    p.keys(start, "start", {"x", "y", "heading_deg"})
    start_pose = (
        p.number(start["x"], "start.x"),
        p.number(start["y"], "start.y"),
        math.radians(p.number(start["heading_deg"], "start.heading_deg")),
    )
    laps = data.get("laps", 1)
    if not isinstance(laps, int) or isinstance(laps, bool) or laps < 1:
        p.fail("laps", f"must be a whole number >= 1, got {laps!r}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        p.fail("name", f"must be a non-empty string, got {name!r}")

    world = World(
        name=name,
        segments=np.vstack(segments),
        start=start_pose,
        waypoints=p.points(data["waypoints"], "waypoints", 2),
        laps=laps,
        smoke=smoke,
    )
    check_route(world, source)
    return world


def world_to_dict(world: World) -> dict:
    """The world as world-file YAML data (every wall segment a two-point polyline), so that
    load_world reads back the same geometry (world_hash), route and laps."""
    return {
        "name": world.name,
        "laps": world.laps,
        "start": {"x": float(world.start[0]), "y": float(world.start[1]), "heading_deg": math.degrees(world.start[2])},
        "walls": np.asarray(world.segments, dtype=np.float64).reshape(-1, 2, 2).tolist(),
        "smoke": [{"polygon": np.asarray(r.polygon, dtype=np.float64).tolist(), "sigma": float(r.sigma)} for r in world.smoke],
        "waypoints": np.asarray(world.waypoints, dtype=np.float64).tolist(),
    }


def check_route(world: World, source: str = "<world>", clearance: float = 0.2) -> None:
    """Raise ValueError if the start is not enclosed by the walls (a quarter of the directions
    from it, or more, meet none: more than doorways let out), if it or a waypoint lies closer
    than `clearance` to a wall, or if a leg of the route (_route) passes that close."""
    x, y, _ = world.start
    directions = np.linspace(-math.pi, math.pi, ENCLOSURE_RAYS, endpoint=False)
    reach = max(np.ptp(world.segments[:, [0, 2]]), np.ptp(world.segments[:, [1, 3]])) * 2.0 + 1.0
    escaping = int(np.count_nonzero(~np.isfinite(ray_cast(world.segments, (x, y), directions, reach)[0])))
    if 4 * escaping >= ENCLOSURE_RAYS:
        raise ValueError(f"{source}: start: ({x}, {y}) lies outside the walls ({escaping} of {ENCLOSURE_RAYS} "
                         "directions from it meet no wall; a wall is an open polyline: repeat its first point "
                         "to close it)")
    route = _route(world)
    names = ["start"] + [f"waypoints[{i}]" for i in range(len(world.waypoints))] + ["waypoints[0]"]
    for name, point in zip(names, route[:-1]):
        nearest = float(point_segment_distance(point, world.segments).min())
        if nearest < clearance:
            raise ValueError(f"{source}: {name}: ({point[0]:g}, {point[1]:g}) lies {nearest:.2f} m from a wall, "
                             f"closer than {clearance} m")
    for i in range(len(route) - 1):
        a, b = route[i], route[i + 1]
        length = float(np.hypot(*(b - a)))
        if length == 0.0:
            continue
        heading = math.atan2(*(b - a)[::-1])
        # Three parallel rays, the centre one and one either side at the clearance distance.
        normal = np.array([-math.sin(heading), math.cos(heading)]) * clearance
        for offset in (0.0, 1.0, -1.0):
            r, _ = ray_cast(world.segments, a + offset * normal, np.array([heading]), length)
            if np.isfinite(r[0]):
                closing = " (the loop's closing leg, driven between laps)" if i == len(route) - 2 else ""
                raise ValueError(
                    f"{source}: waypoints: the leg {names[i]} -> {names[i + 1]}{closing} "
                    f"passes within {clearance} m of a wall"
                )


def _route(world: World) -> np.ndarray:
    """The route's corners: the start, then the waypoint loop back to its first waypoint."""
    return np.vstack([world.start[:2], world.waypoints, world.waypoints[:1]])


def route_meets_smoke(world: World, step: float = 0.1) -> bool:
    """Whether the route (_route) passes through smoke anywhere, in steps of `step` metres
    along its legs."""
    return _first_smoke(world, _route(world), step) is not None


def _first_smoke(world: World, corners: np.ndarray, step: float) -> float | None:
    """How far along the path through `corners` the smoke begins (sampled every `step` metres
    along each leg), or None where it never does."""
    done = 0.0
    for a, b in zip(corners, corners[1:]):
        length = float(np.hypot(*(b - a)))
        n = max(2, int(length / step) + 1)
        smoky = np.flatnonzero(world.smoke_density(np.linspace(a, b, n)) > 0.0)
        if len(smoky):
            return float(done + smoky[0] / (n - 1) * length)
        done += length
    return None


class _Parser:
    """Small validators that name the file and the field in every error."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, message: str):
        raise ValueError(f"{self.source}: {where}: {message}")

    def list(self, value, where: str) -> list:
        if not isinstance(value, list):
            self.fail(where, f"must be a list, got {type(value).__name__}")
        return value

    def keys(self, value, where: str, required: set[str]) -> None:
        if not isinstance(value, dict):
            self.fail(where, f"must be a mapping with {sorted(required)}")
        missing, unknown = required - set(value), set(value) - required
        if unknown:  # first: a misspelt field is also a missing one
            lacking = f"; {', '.join(sorted(missing))} missing" if missing else ""
            self.fail(f"{where}.{sorted(unknown)[0]}", f"unknown field (expected {sorted(required)}{lacking})")
        if missing:
            self.fail(f"{where}.{sorted(missing)[0]}", "is required")

    def number(self, value, where: str) -> float:
        if isinstance(value, str) and YAML12_FLOAT.fullmatch(value):
            value = float(value)  # YAML 1.1 (PyYAML) reads 3e-1 as text; YAML 1.2 and users read a number
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(where, f"must be a finite number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:
            self.fail(where, f"must be a finite number, got one of {len(str(value))} digits")
        if not math.isfinite(value):
            self.fail(where, f"must be a finite number, got {value!r}")
        return value

    def positive(self, value, where: str) -> float:
        x = self.number(value, where)
        if x <= 0.0:
            self.fail(where, f"must be > 0, got {x}")
        return x

    def point(self, value, where: str) -> np.ndarray:
        if not isinstance(value, list) or len(value) != 2:
            self.fail(where, f"must be a point [x, y], got {value!r}")
        return np.array([self.number(v, f"{where}[{i}]") for i, v in enumerate(value)])

    def points(self, value, where: str, minimum: int) -> np.ndarray:
        pts = self.list(value, where)
        if len(pts) < minimum:
            self.fail(where, f"needs at least {minimum} points [x, y], got {len(pts)}")
        return np.array([self.point(v, f"{where}[{i}]") for i, v in enumerate(pts)])

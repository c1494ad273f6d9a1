"""World files, validation, hashing, the shipped worlds and the generator."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import ndimage

from s2l_slam.sim.generator import generate_world
from s2l_slam.sim.robot import Robot, RobotConfig
from s2l_slam.sim.scenario import Scenario, SimConfig, route_notes
from s2l_slam.sim.world import check_route, default_world_path, load_world, world_hash

WORLDS = default_world_path().parent
OFFICE_TEXT = default_world_path().read_text()


def write_world(tmp_path: Path, data) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def office_data() -> dict:
    return yaml.safe_load(OFFICE_TEXT)


def test_office_world_layout():
    world = load_world(default_world_path())
    xmin, ymin, xmax, ymax = world.bounds()
    assert (xmax - xmin, ymax - ymin) == (20.0, 15.0)
    assert len(world.smoke) == 1 and 1.0 <= world.smoke[0].sigma <= 3.0
    assert world.laps >= 2


def test_office_route_passes_through_smoke_on_every_lap():
    world = load_world(default_world_path())
    robot = Robot(world, RobotConfig(), np.random.default_rng(0))
    smoky_laps = set()
    while not robot.done:
        robot.step(0.02)
        if world.smoke_density(robot.pose[:2])[0] > 0.0:
            smoky_laps.add(robot.lap)
    assert smoky_laps == set(range(world.laps))
    np.testing.assert_allclose(robot.pose[:2], world.waypoints[-1], atol=RobotConfig().waypoint_radius)


def test_office_default_run_scan_count_and_smoke_share():
    scans = smoky = 0
    for frame in Scenario(seed=0).scans():
        scans += 1
        smoky += frame.smoke_density > 0.0 or frame.scan.looks_into_smoke
    assert 1400 <= scans <= 1650
    assert 0.28 <= smoky / scans <= 0.40


@pytest.mark.parametrize("name", ["eval_lab", "eval_hall", "eval_ring", "eval_ring_startsmoke", "eval_lcorridor"])
def test_evaluation_worlds_load_and_differ_from_the_office(name):
    world = load_world(WORLDS / f"{name}.yaml")
    assert world.name == name and world.smoke
    assert world_hash(world) != world_hash(load_world(default_world_path()))


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d.pop("walls"), "walls: is required"),
        (lambda d: d.update(wals=[]), "wals: unknown field"),
        (lambda d: d["walls"].__setitem__(1, [[0, 6.5]]), "walls[1]: needs at least 2 points"),
        (lambda d: d["walls"][2].__setitem__(0, [3.5, "x"]), "walls[2][0][1]: must be a finite number"),
        (lambda d: d["blocks"].__setitem__(0, [[0, 0], [1, 1]]), "blocks[0]: needs at least 3 points"),
        (lambda d: d["columns"][0].update(radius=-1), "columns[0].radius: must be > 0"),
        (lambda d: d["arcs"][0].pop("to_deg"), "arcs[0].to_deg: is required"),
        (lambda d: d["smoke"][0].update(sigma=-2), "smoke[0].sigma: must be >= 0"),
        (lambda d: d["smoke"][0].update(density=1), "smoke[0].density: unknown field"),
        (lambda d: d["start"].pop("heading_deg"), "start.heading_deg: is required"),
        (lambda d: d.update(laps=0), "laps: must be a whole number >= 1"),
        (lambda d: d.update(waypoints=[[8, 7.5]]), "waypoints: needs at least 2 points"),
        (lambda d: d["waypoints"].__setitem__(2, [1.0, 3.5]), "waypoints: the leg waypoints[1] -> waypoints[2]"),
        (lambda d: d["start"].update(x=50), "start: (50.0, 7.5) lies outside the walls"),
        (lambda d: d["start"].update(x=20.5), "start: (20.5, 7.5) lies outside the walls (19 of 36 directions"),
        (lambda d: d["start"].update(x=0.1), "start: (0.1, 7.5) lies 0.10 m from a wall, closer than 0.2 m"),
        (lambda d: d["arcs"][0].update(to_deg=d["arcs"][0]["from_deg"]), "arcs[0].to_deg: must lie within a turn"),
        (lambda d: d["arcs"][0].update(from_deg=270, to_deg=0), "(an arc through 0 deg ends past 360"),
        (lambda d: d["columns"][0].update(radius=10**400), "columns[0].radius: must be a finite number, got one of 401"),
        (lambda d: d["smoke"][0].update(polygon=[[6, 0], [14, 6.5], [14, 0], [6, 6.5]]), "smoke[0].polygon: crosses itself"),
        (lambda d: d["blocks"].__setitem__(0, [[3, 3], [4, 3.6], [4, 3], [3, 3.6]]), "blocks[0]: crosses itself"),
        (lambda d: d["smoke"][0].update(sigam=d["smoke"][0].pop("sigma")), "smoke[0].sigam: unknown field (expected "
         "['polygon', 'sigma']; sigma missing)"),
        (lambda d: d["waypoints"].append([1.0, 3.5]), "(the loop's closing leg, driven between laps)"),
    ],
)
def test_malformed_world_names_file_and_field(tmp_path, edit, field):
    data = office_data()
    edit(data)
    path = write_world(tmp_path, data)
    with pytest.raises(ValueError) as err:
        load_world(path)
    assert str(path) in str(err.value) and field in str(err.value)


def test_route_notes_tell_the_route_s_length_and_warn_of_what_would_spoil_the_runs():
    office = load_world(default_world_path())
    about, warnings = route_notes(office, SimConfig())
    x, y, heading = office.start
    assert about == "the route is 92 m long: 1552 scans, 2.6 min simulated" and not warnings
    robot = Robot(office, SimConfig().robot, np.random.default_rng(5))  # another seed's odometry noise
    ticks = 0
    while not robot.done:
        robot.step(1 / SimConfig().robot.control_rate_hz)
        ticks += 1
    assert ticks // 5 == 1552
    assert "before the route reaches its smoke (at scan 85)" in route_notes(office, SimConfig(), max_steps=84)[1][0]
    assert not route_notes(office, SimConfig(), max_steps=85)[1]
    circling = dataclasses.replace(SimConfig(), robot=dataclasses.replace(SimConfig().robot, max_turn_rate=0.01))
    behind = dataclasses.replace(office, waypoints=np.array([[x - 2.0 * math.cos(heading), y - 2.0 * math.sin(heading)]]),
                                 laps=1)
    assert "has not finished its route" in route_notes(behind, circling)[1][0]
    millimetres = dataclasses.replace(office, segments=office.segments * 1000.0, start=(1000.0 * x, 1000.0 * y, heading),
                                      waypoints=office.waypoints * 1000.0, smoke=[])
    assert any("in metres?" in w for w in route_notes(millimetres, SimConfig())[1])


def test_numbers_in_exponent_notation_and_merge_keys(tmp_path):
    """PyYAML (YAML 1.1) reads 3e-1 as text; YAML 1.2 and the world's author read a number."""
    data = office_data()
    data["columns"][0]["radius"] = "3e-1"
    written = load_world(write_world(tmp_path, data))
    data["columns"][0]["radius"] = 0.3
    assert world_hash(written) == world_hash(load_world(write_world(tmp_path, data)))
    smoke = "  - {polygon: [[6, 0], [14, 0], [14, 6.5], [6, 6.5]], sigma: 2.0}"
    assert smoke in OFFICE_TEXT
    path = tmp_path / "merged.yaml"  # a merge key (<<) is no key given twice
    path.write_text(OFFICE_TEXT.replace(smoke, "  - {<<: {sigma: 2.0}, polygon: [[6, 0], [14, 0], [14, 6.5], [6, 6.5]]}"))
    assert world_hash(load_world(path)) == world_hash(load_world(default_world_path()))


def test_not_yaml_and_not_a_mapping(tmp_path):
    for text, message in (("walls: [[0, 0]", r"w.yaml:1:\d+: not valid YAML: expected"), ("- 1\n- 2\n", "must be a mapping"),
                          (OFFICE_TEXT + "laps: 3\n", r"w.yaml:\d+:1: not valid YAML: 'laps' is given twice")):
        path = tmp_path / "w.yaml"
        path.write_text(text)
        with pytest.raises(ValueError, match=message):
            load_world(path)


def test_world_hash_is_stable_and_follows_geometry(tmp_path):
    office = load_world(default_world_path())
    assert world_hash(office) == world_hash(load_world(default_world_path()))
    renamed = office_data()
    renamed["name"] = "other"
    renamed["laps"] = 5
    assert world_hash(load_world(write_world(tmp_path, renamed))) == world_hash(office)
    moved = office_data()
    moved["blocks"][0][0] = [0.6, 0.5]
    assert world_hash(load_world(write_world(tmp_path, moved))) != world_hash(office)
    assert world_hash(office.with_smoke_sigma(0.3)) != world_hash(office)


def test_generator_is_deterministic_by_seed():
    a, b = generate_world(7), generate_world(7)
    assert world_hash(a) == world_hash(b)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    assert a.start == b.start


def test_generator_makes_many_different_valid_office_worlds():
    worlds = [generate_world(seed) for seed in range(40)]
    assert len({world_hash(w) for w in worlds}) == 40
    extents = []
    oblique = curved = smoky = 0
    for w in worlds:
        check_route(w, w.name)  # the route is clear of walls
        xmin, ymin, xmax, ymax = w.bounds()
        extents.append((xmax - xmin) * (ymax - ymin))
        # Orientation of every wall relative to the corridor (the first wall), modulo 90 deg.
        seg = w.segments
        angles = np.arctan2(seg[:, 3] - seg[:, 1], seg[:, 2] - seg[:, 0])
        relative = np.degrees((angles - angles[0]) % (math.pi / 2))
        off_grid = np.minimum(relative, 90.0 - relative) > 2.0
        oblique += np.any(off_grid)
        # An arc is flattened to chords of 0.1-0.2 m; columns have shorter sides, walls longer.
        lengths = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
        curved += np.count_nonzero((lengths > 0.12) & (lengths <= 0.2 + 1e-9)) >= 5
        smoky += bool(w.smoke)
        assert len(w.waypoints) >= 2 and w.laps == 1
    assert 10 <= smoky <= 30
    assert oblique >= 20 and curved >= 10
    assert max(extents) > 2.0 * min(extents)
    # Walls point every which way across worlds, not along the axes.
    headings = [w.start[2] for w in worlds]
    assert np.std(np.cos(headings)) > 0.5 and np.std(np.sin(headings)) > 0.5


def reaches_outside(world, resolution: float = 0.04) -> bool:
    """Whether free space connects the start to the outside of the walls (a leaky building)."""
    xmin, ymin, xmax, ymax = world.bounds()
    origin = np.array([xmin - 1.0, ymin - 1.0])
    shape = np.ceil((np.array([ymax - ymin, xmax - xmin]) + 2.0) / resolution).astype(int) + 1
    walls = np.zeros(shape, dtype=bool)
    for x1, y1, x2, y2 in world.segments:
        t = np.linspace(0.0, 1.0, int(np.hypot(x2 - x1, y2 - y1) / resolution * 3) + 2)
        cells = np.round((np.stack([x1 + (x2 - x1) * t, y1 + (y2 - y1) * t], 1) - origin) / resolution)
        walls[cells[:, 1].astype(int), cells[:, 0].astype(int)] = True
    labels, _ = ndimage.label(~ndimage.binary_dilation(walls))
    start = np.round((np.array(world.start[:2]) - origin) / resolution).astype(int)
    return labels[start[1], start[0]] == labels[0, 0]


def test_all_worlds_are_closed():
    shipped = [load_world(p) for p in sorted(WORLDS.glob("*.yaml"))]
    for world in shipped + [generate_world(seed) for seed in range(30)]:
        assert not reaches_outside(world), world.name


def test_generator_smoke_switch():
    assert generate_world(3, smoke=True).smoke
    assert not generate_world(3, smoke=False).smoke


def test_smoke_along_rays_agrees_with_point_tests():
    world = load_world(WORLDS / "eval_hall.yaml")  # two smoke regions, one thin, one dense
    rng = np.random.default_rng(0)
    step, count = 0.05, 200
    ranges = (np.arange(count) + 0.5) * step
    for _ in range(20):
        origin = rng.uniform([0.0, 0.0], [22.0, 12.0])
        angles = rng.uniform(-math.pi, math.pi, size=50)
        along = world.smoke_along_rays(origin, angles, step, count)
        unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        points = origin + ranges[None, :, None] * unit[:, None, :]
        expected = world.smoke_density(points.reshape(-1, 2)).reshape(along.shape)
        assert np.count_nonzero(along != expected) <= 2  # a sample exactly on an edge may differ


def test_s2l_world_writes_a_generated_world_that_loads_back_the_same(tmp_path, capsys):
    from s2l_slam.cli import main as s2l

    out = tmp_path / "gen.yaml"
    assert s2l(["world", "--generated", "910002", "--smoke", "--laps", "3", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    generated, loaded = generate_world(910002, smoke=True), load_world(out)
    assert world_hash(loaded) == world_hash(generated)  # so eval-net knows a training world in it
    assert loaded.laps == 3 and len(loaded.smoke) == 1
    np.testing.assert_allclose(loaded.waypoints, generated.waypoints)
    np.testing.assert_allclose(loaded.start, generated.start)
    with pytest.raises(SystemExit) as refused:  # argparse's usage error
        s2l(["world", "--generated", "1", "--laps", "0", "--out", str(tmp_path / "x.yaml")])
    assert refused.value.code == 2 and "--laps" in capsys.readouterr().err and not (tmp_path / "x.yaml").exists()


def test_a_route_that_meets_no_smoke_is_told_apart():
    from s2l_slam.sim.world import route_meets_smoke

    office = load_world(default_world_path())
    assert route_meets_smoke(office)
    assert not route_meets_smoke(office.with_smoke_sigma(0.0))

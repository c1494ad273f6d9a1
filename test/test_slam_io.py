"""CARMEN ROBOTLASER1/RAWLASER1/ODOM parsing, map_server PGM + YAML, TUM trajectories, grid accessors."""

import numpy as np
import pytest
import yaml

from s2l_slam.slam.carmen import read_carmen
from s2l_slam.slam.grid import OccupancyGrid
from s2l_slam.slam.io import read_tum, write_map_png, write_map_server, write_tum


def test_robotlaser1_uses_its_own_angles_offset_and_max_range(tmp_path):
    ranges = " ".join(["2.0"] * 4 + ["30.0"])
    line = (f"ROBOTLASER1 0 -1.0 2.0 0.5 30.0 0.01 0 5 {ranges} 0 "
            "1.2 0.0 0.1 1.0 0.0 0.1 0.0 0.0 0.5 0.3 0.0 123.5 host 123.6\n"
            "ODOM 1.0 2.0 0.3 0.1 0.0 0.0 124.0 host 124.1\n")
    path = tmp_path / "log.clf"
    path.write_text(line)
    log = read_carmen(path)
    (scan,) = log.scans
    np.testing.assert_allclose(scan.angles, [-1.0, -0.5, 0.0, 0.5, 1.0])
    assert np.isposinf(scan.ranges[-1]) and scan.range_max == 30.0
    # 0.2 m ahead of the robot in the odometry frame, seen from the robot turned by 0.1 rad
    np.testing.assert_allclose(scan.laser_pose, [0.2 * np.cos(0.1), -0.2 * np.sin(0.1), 0.0], atol=1e-12)
    np.testing.assert_allclose(scan.odom_pose, [1.0, 0.0, 0.1])
    assert scan.stamp == 123.5
    np.testing.assert_allclose(log.odom_poses, [[1.0, 2.0, 0.3]])
    path.write_text("FLASER 3 1.0 2.0\n")
    with pytest.raises(ValueError, match=r"log.clf:1: malformed FLASER"):
        read_carmen(path)
    # a last line cut off (a logger stopped mid-line) is left out; a malformed line before others is an error
    path.write_text(line + "ROBOTLASER1 0 -1.0 2.0 0.5 30.0 0.01 0 5 1.0 2.")
    assert len(read_carmen(path).scans) == 1
    path.write_text("ROBOTLASER1 0 -1.0 2.0\n" + line)
    with pytest.raises(ValueError, match=r"log.clf:1: malformed ROBOTLASER1"):
        read_carmen(path)
    path.write_bytes(line.replace("123.5", "12\xff3.5").encode("latin-1") + line.encode())  # a stray byte
    with pytest.raises(ValueError, match=r"log.clf:1: malformed ROBOTLASER1"):
        read_carmen(path)


def test_rawlaser1_takes_its_pose_from_odom_and_its_mounting_from_params(tmp_path):
    raw = "RAWLASER1 0 -1.0 2.0 1.0 30.0 0.01 0 3 2.0 30.0 2.5 0 {} host 0.0\n"
    path = tmp_path / "log.clf"
    path.write_text("PARAM robot_frontlaser_offset 0.25\nPARAM robot_frontlaser_side_offset 0.05\n"
                    "ODOM 0.0 0.0 3.0 0.1 0.0 0.0 1.0 host 1.0\n" + raw.format(1.5)
                    + "ODOM 1.0 2.0 -3.0 0.1 0.0 0.0 2.0 host 2.0\n")
    (scan,) = read_carmen(path).scans
    np.testing.assert_allclose(scan.angles, [-1.0, 0.0, 1.0])
    assert np.isposinf(scan.ranges[1]) and scan.range_max == 30.0 and scan.stamp == 1.5
    # halfway, the heading turning the short way through pi
    np.testing.assert_allclose(scan.odom_pose, [0.5, 1.0, -np.pi], atol=1e-12)  # wrapped to [-pi, pi)
    np.testing.assert_allclose(scan.laser_pose, [0.25, 0.05, 0.0])
    flaser = "FLASER 3 1.0 1.0 1.0 0.0 0.0 0.0 0.0 0.0 0.0 1.5 host 1.5\n"
    path.write_text(raw.format(2.5) + raw.format(1.5) + "ODOM 0.0 0.0 3.0 0.1 0.0 0.0 1.0 host 1.0\n")
    assert [s.stamp for s in read_carmen(path).scans] == [1.5, 2.5]  # in stamp order, as the SLAM needs them
    path.write_text(flaser + raw.format(1.5))  # the same reading logged twice: the one with a pose wins
    assert [s.stamp for s in read_carmen(path).scans] == [1.5] and read_carmen(path).scans[0].angles.size == 3
    path.write_text(raw.format(1.5) + raw.format(2.5))  # a LiDAR logged alone: scan matching alone
    assert [s.odom_pose for s in read_carmen(path).scans] == [None, None]


def test_a_corrected_log_s_laser_poses_are_not_taken_for_a_mounting(tmp_path, caplog):
    """Some published logs carry a SLAM's corrected pose in the laser triplet: the difference to
    the odometry is its drift, not where the laser sits on the robot."""
    def line(kind, k, laser):
        return f"{kind} 3 1.0 1.0 1.0 {' '.join(map(str, laser))} {k * 0.5} 0.0 0.0 {k}.0 host {k}.0"
    front = [line("FLASER", k, (k * 0.5 + 0.2, 0.0, 0.0)) for k in range(10)]  # mounted 0.2 m ahead
    rear = [line("RLASER", k, (k * 0.5 - 0.1, 0.0, np.pi if k % 2 else -np.pi)) for k in range(10)]  # 0.1 m behind, turned
    path = tmp_path / "log.clf"
    path.write_text("\n".join(front + rear) + "\n")
    scans = read_carmen(path).scans  # front and rear alternate, in stamp order
    np.testing.assert_allclose([s.laser_pose[:2] for s in scans], [[0.2, 0.0], [-0.1, 0.0]] * 10, atol=1e-9)
    assert not caplog.records
    corrected = [line("FLASER", k, (k * 0.52, 0.01 * k, 0.003 * k)) for k in range(10)]  # 2 % and 0.2 deg a step off
    path.write_text("PARAM robot_frontlaser_offset 0.15\n" + "\n".join(corrected + rear) + "\n")
    scans = read_carmen(path).scans
    np.testing.assert_allclose([s.laser_pose for s in scans[::2]], [[0.15, 0.0, 0.0]] * 10)
    np.testing.assert_allclose([s.laser_pose[:2] for s in scans[1::2]], [[-0.1, 0.0]] * 10, atol=1e-9)
    assert "FLASER lines' laser poses are not the odometry's" in caplog.text


def test_laser_lines_whose_odometry_never_changes_take_it_from_odom_lines_or_have_none(tmp_path, caplog):
    """A LiDAR logged alone writes zeros where the odometry goes: that is no odometry, not a
    robot standing still while its scans move (unless ODOM lines have it)."""
    lines = [f"FLASER 3 1.0 {1.0 + 0.1 * k} 1.0 0.0 0.0 0.0 0.0 0.0 0.0 {k}.0 host {k}.0" for k in range(5)]
    path = tmp_path / "log.clf"
    path.write_text("\n".join(lines) + "\n")
    assert all(s.odom_pose is None for s in read_carmen(path).scans)
    assert "odometry never changes" in caplog.text
    odom = [f"ODOM {0.5 * k} 0.0 0.0 0 0 0 {k}.0 host {k}.0" for k in range(5)]
    path.write_text("\n".join(lines + odom) + "\n")  # the ODOM lines have it
    np.testing.assert_allclose([s.odom_pose for s in read_carmen(path).scans], [[0.5 * k, 0.0, 0.0] for k in range(5)])
    lines[-1] = lines[-1].replace("0.0 0.0 0.0 0.0 0.0 0.0 4.0", "0.0 0.0 0.1 0.0 0.0 0.1 4.0")  # one turn: odometry
    path.write_text("\n".join(lines) + "\n")
    assert all(s.odom_pose is not None for s in read_carmen(path).scans)


def test_a_stamp_far_out_of_sequence_is_left_out_and_a_clock_set_back_is_refused(tmp_path, caplog):
    """Two lasers merged into one log interleave (sorted); one line with a glitched clock would
    be sorted to the far end of the log, where its odometry is a jump: it is left out."""
    def line(kind, t):
        return f"{kind} 3 1.0 1.0 1.0 {t} 0.0 0.0 {t} 0.0 0.0 {t} host {t}"
    stamps = [0.2 * k for k in range(20)]
    lines = [line(kind, round(t + offset, 3)) for t in stamps for kind, offset in (("FLASER", 0.0), ("RLASER", -0.15))]
    lines[10] = line("FLASER", 1e9)  # a clock's glitch, ahead
    lines[21] = line("RLASER", 0.0)  # and behind
    path = tmp_path / "log.clf"
    path.write_text("\n".join(lines) + "\n")
    got = [s.stamp for s in read_carmen(path).scans]
    assert len(got) == 38 and got == sorted(got) and max(got) < 4.0
    assert "2 line(s) stamped far out of sequence left out (the first: line 11, FLASER" in caplog.text
    assert "go back" not in caplog.text
    caplog.clear()
    path.write_text("\n".join(line("FLASER", t) for t in [*range(20), *range(10, 30)]) + "\n")  # a clock set back 9 s
    with pytest.raises(ValueError, match="log.clf:21: the FLASER stamps go back by 9.0 s from line 20's and stay back"):
        read_carmen(path)
    for glitched in ({7: 100.0, 8: 100.0}, {12: -100.0, 13: -100.0}, {5: 100.0, 6: -100.0}):  # two lines in a row, ahead,
        pair = [float(t) for t in range(20)]                                                # behind, or one of each
        for i, off in glitched.items():
            pair[i] += off
        path.write_text("\n".join(line("FLASER", t) for t in pair) + "\n")
        assert [s.stamp for s in read_carmen(path).scans] == [float(t) for t in range(20) if t not in glitched]
    swapped = [3.4 * k for k in range(20)]  # Intel's 3.4 s a scan, two neighbouring lines swapped
    swapped[11], swapped[12] = swapped[12], swapped[11]
    path.write_text("\n".join(line("FLASER", round(t, 1)) for t in swapped) + "\n")
    got = [s.stamp for s in read_carmen(path).scans]
    assert len(got) == 20 and got == sorted(got)


def test_a_laser_saying_nothing_seen_at_its_shorter_range_has_no_returns_there(tmp_path):
    """A SICK in its 8 m mode logs 'nothing seen' as 8.19 m, far below FLASER's 81 m convention."""
    lines = [f"FLASER 4 2.{k:02d} 8.19 3.5 8.19 0.0 0.0 0.0 0.0 0.0 0.0 {k}.0 host {k}.0" for k in range(60)]
    path = tmp_path / "log.clf"
    path.write_text("\n".join(lines) + "\n")
    scans = read_carmen(path).scans
    assert all(np.isposinf(s.ranges[[1, 3]]).all() and np.isfinite(s.ranges[[0, 2]]).all() for s in scans)
    assert scans[0].range_max == 8.19
    path.write_text("\n".join(lines[:40]) + "\n")  # 80 repeats are too few to tell
    assert all(np.isfinite(s.ranges).all() for s in read_carmen(path).scans)
    lines[0] = lines[0].replace("8.19 3.5 8.19", "8.20 3.5 8.17")  # the largest reading, seen once, is a wall
    path.write_text("\n".join(lines) + "\n")
    assert all(np.isfinite(s.ranges).all() for s in read_carmen(path).scans)


def test_slam_log_writes_trajectory_map_and_relations_metrics(tmp_path, capsys):
    """`s2l slam-log` on a small log without odometry (a 6 m x 4 m room with a pillar, the laser
    moving 0.1 m a scan): a pose for every scan, the map in both formats, and the metrics."""
    import json

    from s2l_slam.cli import main
    from s2l_slam.sim.geometry import ray_cast
    from s2l_slam.slam.carmen import flaser_angles

    room = np.array([[0, 0, 6, 0], [6, 0, 6, 4], [6, 4, 0, 4], [0, 4, 0, 0], [4, 1.5, 4.4, 1.5], [4.4, 1.5, 4.4, 2.5]])
    truth = np.array([[1.0 + 0.1 * k, 1.5 + 0.02 * k, 0.05 * k] for k in range(25)])
    angles = flaser_angles(181)
    lines = []
    for k, (x, y, th) in enumerate(truth):
        ranges, _ = ray_cast(room, (x, y), th + angles, 50.0)
        lines.append(f"FLASER 181 {' '.join(f'{r:.3f}' for r in ranges)} 0 0 0 0 0 0 {100 + 0.2 * k:.1f} host 0")
    log = tmp_path / "room.clf"
    log.write_text("\n".join(lines) + "\n")
    relations = tmp_path / "room.relations"
    rows = []
    for a, b in [(k, k + 1) for k in range(24)] + [(0, 24)]:
        d = np.array([*(truth[b, :2] - truth[a, :2]), 0.0])
        c, s_ = np.cos(truth[a, 2]), np.sin(truth[a, 2])
        rows.append(f"{100 + 0.2 * a:.1f} {100 + 0.2 * b:.1f} {c * d[0] + s_ * d[1]:.6f} {-s_ * d[0] + c * d[1]:.6f} 0 0 0 "
                    f"{truth[b, 2] - truth[a, 2]:.6f}")
    relations.write_text("\n".join(rows) + "\n")
    out = tmp_path / "out"
    assert main(["slam-log", str(log), "--relations", str(relations), "--out", str(out), "--json", str(out / "m.json")]) == 0
    metrics = json.loads((out / "m.json").read_text())
    assert metrics["scans"] == metrics["path_poses"] == 25 and metrics["odometry"] is False
    assert metrics["n_relations"] == 25 and metrics["abs_trans_err_mean_m"] < 0.02 and metrics["abs_rot_err_mean_deg"] < 0.5
    assert len(read_tum(out / "trajectory.tum")[0]) == 25
    assert all((out / name).exists() for name in ("map.pgm", "map.yaml", "map.png", "map_path.png"))
    # relations on another clock, or an output onto an input, are refused before the run
    shifted = tmp_path / "shifted.relations"
    shifted.write_text("".join(f"{1000 + float(r.split()[0])} {1000 + float(r.split()[1])} {' '.join(r.split()[2:])}\n" for r in rows))
    elsewhere = tmp_path / "elsewhere"
    assert main(["slam-log", str(log), "--relations", str(shifted), "--out", str(elsewhere), "--json", str(elsewhere / "m.json")]) == 2
    assert main(["slam-log", str(log), "--out", str(elsewhere), "--json", str(log)]) == 2
    errors = capsys.readouterr().err
    assert "none of its 25 relations has both ends within --max-dt 0.01 s" in errors and "is one of the inputs" in errors
    assert not elsewhere.exists()
    # the same log in millimetres: every reading over a SICK's "nothing seen", in many values
    mm = tmp_path / "mm.clf"
    mm.write_text("".join(" ".join([*t[:2], *(f"{1000 * float(r):.0f}" for r in t[2:183]), *t[183:]]) + "\n"
                          for t in (line.split() for line in lines)))
    assert main(["slam-log", str(mm), "--out", str(elsewhere), "--json", str(elsewhere / "m.json")]) == 2
    assert "are they in millimetres? CARMEN logs give metres" in capsys.readouterr().err and not elsewhere.exists()


def test_map_server_files_and_png(tmp_path):
    log_odds = np.zeros((3, 4), np.float32)
    log_odds[0, 0], log_odds[2, 3] = 5.0, -5.0  # occupied at the origin corner, free at the far one
    log_odds[1, 2] = 0.3  # seen, undecided (p 0.57)
    observed = log_odds != 0
    grid = OccupancyGrid(log_odds, observed, np.array([-1.0, 2.0]), 0.05)
    pgm, meta = write_map_server(grid, tmp_path / "map")
    header, pixels = pgm.read_bytes().split(b"255\n", 1)
    assert header.startswith(b"P5") and b"4 3" in header
    image = np.frombuffer(pixels, np.uint8).reshape(3, 4)
    assert image[2, 0] == 0 and image[0, 3] == 254 and image[1, 1] == 205  # rows run from max y down
    info = yaml.safe_load(meta.read_text())
    assert info["image"] == "map.pgm" and info["resolution"] == 0.05 and info["origin"] == [-1.0, 2.0, 0.0]
    assert write_map_png(grid, tmp_path / "map.png").stat().st_size > 0
    # /map is trinary as map_server publishes it: Nav2's static layer takes only 100 for a wall
    np.testing.assert_array_equal(grid.occupancy_values()[::-1], (image == 0) * 100 + (image == 205) * -1)


def test_tum_round_trip(tmp_path):
    stamps = np.array([1.5, 2.5])
    poses = np.array([[1.0, 2.0, 0.3], [-1.0, 0.5, -3.0]])
    write_tum(tmp_path / "t.tum", stamps, poses)
    s, p = read_tum(tmp_path / "t.tum")
    np.testing.assert_allclose(s, stamps)
    np.testing.assert_allclose(p, poses, atol=1e-6)


@pytest.mark.parametrize("text, says", [
    ("# comment\n1 0 0 0 0 0 0 1\n2 0 0 nan 0 0 0 1\n", r"t.tum:3: not 8 finite numbers"),
    ("1 0 0 0 0 0 0 1\n2,0,0,0,0,0,0,1\n", r"t.tum:2: not 8 finite numbers"),
    ("1 0 0\n", r"t.tum:1: not 8 finite numbers"),
    ("# only a comment\n\n", r"t.tum: no rows"),
])
def test_a_malformed_tum_file_is_one_error_naming_its_line(tmp_path, text, says):
    (tmp_path / "t.tum").write_text(text)
    with pytest.raises(ValueError, match=says):
        read_tum(tmp_path / "t.tum")

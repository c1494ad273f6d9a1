"""`s2l figure world|smoke` write their pictures."""

from s2l_slam.cli import main


def test_figure_world_and_smoke(tmp_path, capsys):
    world_png, smoke_png = tmp_path / "world.png", tmp_path / "smoke.png"
    assert main(["figure", "world", "--generated", "3", "--out", str(world_png)]) == 0
    assert main(["figure", "smoke", "--pose", "9", "3.5", "0", "--out", str(smoke_png)]) == 0
    for png in (world_png, smoke_png):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "odometry drift" in capsys.readouterr().out


def test_figure_reports_a_bad_world_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("walls: []\n")
    assert main(["figure", "world", "--world", str(bad), "--out", str(tmp_path / "x.png")]) == 2
    assert "start: is required" in capsys.readouterr().err


def test_figure_smoke_refuses_a_pose_off_the_world(tmp_path, capsys):
    for pose in (["100", "100", "0"], ["5", "5", "nan"]):
        assert main(["figure", "smoke", "--pose", *pose, "--out", str(tmp_path / "x.png")]) == 2
        assert "not a pose within the bounds of the world's walls" in capsys.readouterr().err

"""`hybridd calibrate-camera` on rendered images: the file, the report, errors naming files."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hybridd.camera import calfile
from hybridd.camera.synthetic import calibration_sequence, write_sequence
from hybridd.geometry.metrics import pose_error

cv2 = pytest.importorskip("cv2")


def hybridd(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hybridd", *args], capture_output=True, timeout=120, text=True
    )


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """10 rendered stations (2x2 supersampling to stay fast) written as PNGs + poses.jsonl."""
    seq = calibration_sequence(10, seed=4, supersample=2)
    d = tmp_path_factory.mktemp("camseq")
    images, poses = write_sequence(seq, d)
    return seq, images, poses, d


def test_writes_the_calibration_file_and_report(session, tmp_path):
    seq, images, poses, _ = session
    out = tmp_path / "camera.toml"
    r = hybridd("calibrate-camera", *map(str, images), "--poses", str(poses), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "reprojection RMS" in r.stdout and "cam_009.png" in r.stdout
    cf = calfile.read(out)
    rot, trans = pose_error(cf.T_fixture_camera, seq.T_fixture_camera)
    assert rot < 0.2 and trans < 1.5, (rot, trans)
    assert np.allclose(cf.camera.K_px, seq.camera.K_px, rtol=0.005)
    assert cf.names == seq.names and list(cf.t_ns) == [int(t) for t in seq.t_ns]


def test_image_without_a_pose_exits_2_naming_it(session, tmp_path):
    _, images, _, d = session
    poses = tmp_path / "poses.jsonl"
    lines = (d / "poses.jsonl").read_text().splitlines()
    poses.write_text("\n".join(lines[:-1]) + "\n")  # the last image has no line
    r = hybridd(
        "calibrate-camera", *map(str, images), "--poses", str(poses), "--out", str(tmp_path / "o")
    )
    assert r.returncode == 2
    assert "1 image(s) have no pose and time stamp" in r.stderr and "cam_009.png" in r.stderr
    assert not (tmp_path / "o").exists()


def test_no_target_and_too_few_images_exit_1_naming_files(session, tmp_path):
    _, images, poses, _ = session
    blank = tmp_path / "cam_000.png"
    cv2.imwrite(str(blank), np.full((480, 640), 110, np.uint8))
    # five good images plus one without the board: too few with the target
    chosen = [blank, *images[1:6]]
    r = hybridd("calibrate-camera", *map(str, chosen), "--poses", str(poses), "--out", "x.toml")
    assert r.returncode == 1
    assert "no 9x6 chessboard found in 1 image(s): cam_000.png; 5 left" in r.stderr
    r = hybridd("calibrate-camera", *map(str, images[:3]), "--poses", str(poses), "--out", "x")
    assert r.returncode == 1 and "3 image(s) given (cam_000.png, cam_001.png, cam_002.png)" in (
        r.stderr
    )


def test_bad_poses_line_exits_2_naming_file_and_line(session, tmp_path):
    _, images, _, _ = session
    poses = tmp_path / "p.jsonl"
    poses.write_text(json.dumps({"image": "cam_000.png", "T_world_fixture": np.eye(4).tolist()}))
    r = hybridd("calibrate-camera", str(images[0]), "--poses", str(poses), "--out", "x")
    assert r.returncode == 2
    assert "p.jsonl:1: image 'cam_000.png' has no time stamp 't_ns'" in r.stderr


@pytest.mark.parametrize("command", ["calibrate-camera", "reconstruct"])
def test_without_opencv_the_camera_commands_say_how_to_get_it(command, tmp_path):
    code = (
        "import sys; sys.modules['cv2'] = None\n"  # import cv2 raises ImportError
        "from hybridd.cli import main\n"
        f"sys.exit(main([{command!r}, 'a.png', '--poses', 'p.jsonl', '--camera', 'c.toml',"
        " '--out', 'o']))"
    )
    if command == "calibrate-camera":
        code = code.replace(", '--camera', 'c.toml'", "")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "pip install 'hybridd[camera]'" in r.stderr

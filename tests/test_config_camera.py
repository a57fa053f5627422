"""[[object.camera]] in the configuration: what validates, what check-config refuses, the plan.

As in test_config_check, each case edits the example file (as a user
would) and runs the real `hybridd check-config`; the camera's calibration
file is written with the camera calibration tool's own writer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_camera_live import RECEIVER_CALIBRATION, write_camera_file
from test_config_check import check, example_doc

from hybridd.camera.synthetic import default_T_fixture_camera
from hybridd.config.emulated import emulated_config, write_camera_calibration
from hybridd.config.load import load_config
from hybridd.config.specs import plan
from hybridd.config.toml_out import dumps


def _with_camera(tmp_path: Path, **camera: object) -> dict:
    doc = example_doc(tmp_path)
    write_camera_file(tmp_path / "camera.toml", default_T_fixture_camera())
    doc["object"][0]["camera"] = [{"name": "camera", "calibration": "camera.toml", **camera}]
    return doc


def test_a_camera_validates_and_becomes_a_mount_on_the_fixture(tmp_path, capsys):
    doc = _with_camera(tmp_path, accuracy_limit_mm=5.0, history_s=4.0, max_gap_ms=80.0)
    path = tmp_path / "hybridd.toml"
    path.write_text(dumps(doc))
    rc, lines = check(tmp_path, doc, capsys)
    assert rc == 0 and lines == []
    loaded = load_config(path)
    p = plan(loaded.config, loaded.base_dir)
    (cam,) = p.cameras
    assert (cam.object, cam.name, cam.mount.parent) == ("worker1", "camera", "head")
    assert (cam.history_ns, cam.max_gap_ns) == (4_000_000_000, 80_000_000)
    assert cam.mount.limit.pos_m == pytest.approx(0.005)
    # the calibration's path is relative to the configuration file, as [object] calibration
    assert np.allclose(cam.mount.T_parent_child, default_T_fixture_camera(), atol=1e-12)
    assert np.allclose(cam.mount.cov_mount, np.eye(6) * 1e-8)
    assert p.objects[0].mounts == (cam.mount,)


def test_check_config_counts_the_cameras(tmp_path, capsys):
    from hybridd.cli import main

    path = tmp_path / "hybridd.toml"
    path.write_text(dumps(_with_camera(tmp_path)))
    assert main(["check-config", str(path)]) == 0
    assert "3 component(s), 1 camera(s)" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("camera", "key", "words"),
    [
        ({"calibration": "nope.toml"}, "camera[0].calibration", "nope.toml does not exist"),
        ({"calibration": "."}, "camera[0].calibration", "cannot read camera calibration file"),
        (
            {"calibration": str(RECEIVER_CALIBRATION)},
            "camera[0].calibration",
            "not a camera calibration",
        ),
        ({"name": "left_hand"}, "camera[0].name", "'left_hand' is already component[0]"),
        ({"name": "head"}, "camera[0].name", "'head' is already the fixture's component"),
        ({"focal_mm": 4.0}, "camera[0].focal_mm", "unknown key"),
        ({"history_s": 0.0}, "camera[0].history_s", "greater than 0"),
        ({"name": "cam/1"}, "camera[0].name", "should match pattern"),
    ],
)
def test_each_camera_mistake_exits_2_naming_the_key(tmp_path, capsys, camera, key, words):
    rc, lines = check(tmp_path, _with_camera(tmp_path, **camera), capsys)
    assert rc == 2, lines
    assert len(lines) == 1, lines
    assert f"hybridd.toml: object[0].{key}: " in lines[0] and words in lines[0], lines


def test_two_cameras_need_two_names_and_ros2_names_must_be_tokens(tmp_path, capsys):
    doc = _with_camera(tmp_path)
    doc["object"][0]["camera"].append({"name": "camera", "calibration": "camera.toml"})
    rc, lines = check(tmp_path, doc, capsys)
    assert rc == 2 and len(lines) == 1
    assert "object[0].camera[1].name: 'camera' is already camera[0]" in lines[0]
    doc = _with_camera(tmp_path, name="cam-1")
    doc["output"]["ros2"]["enabled"] = True
    rc, lines = check(tmp_path, doc, capsys)
    assert rc == 2 and len(lines) == 1 and "object[0].camera[0].name: 'cam-1'" in lines[0]


def test_the_emulated_configuration_with_a_camera_validates(tmp_path):
    ports = {}
    for name in ("laser", "magnetic"):
        (tmp_path / name).unlink(missing_ok=True)
        (tmp_path / name).symlink_to("/dev/null")  # a tty stand-in: a character device
        ports[name] = str(tmp_path / name)
    cal = write_camera_calibration(tmp_path / "camera.toml")
    path = tmp_path / "hybridd.toml"
    path.write_text(dumps(emulated_config(ports, camera_calibration=str(cal))))
    loaded = load_config(path)
    (cam,) = plan(loaded.config, loaded.base_dir).cameras
    assert cam.name == "camera" and not cam.mount.cov_mount.any()

"""`hybridd check-config`: the example validates; every kind of mistake exits 2 naming its key.

Each case edits the example file (as a user would), writes it next to real
port files, and runs the real command (in-process through `hybridd.cli.main`
for speed; one case runs it as a subprocess to see the exit status and that
no traceback is printed).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from hybridd.cli import main
from hybridd.config.model import HybriddConfig
from hybridd.config.toml_out import dumps

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "config" / "hybridd.example.toml"
CALIBRATION = ROOT / "config" / "calibration" / "worker1.toml"


def example_doc(tmp_path: Path) -> dict:
    """The example as a dict, its ports made real devices under tmp_path (links to /dev/null,
    as /dev/serial/by-id links to a tty)."""
    doc = tomllib.loads(EXAMPLE.read_text())
    for name in ("laser", "magnetic"):
        (tmp_path / name).unlink(missing_ok=True)
        (tmp_path / name).symlink_to("/dev/null")  # a tty stand-in: a character device
    doc["laser"][0]["port"] = str(tmp_path / "laser")
    doc["object"][0]["magnetic"]["port"] = str(tmp_path / "magnetic")
    doc["object"][0]["calibration"] = str(CALIBRATION)
    return doc


def check(tmp_path: Path, doc_or_text: dict | str, capsys, *extra: str) -> tuple[int, list[str]]:
    path = tmp_path / "hybridd.toml"
    path.write_text(doc_or_text if isinstance(doc_or_text, str) else dumps(doc_or_text))
    capsys.readouterr()
    rc = main(["check-config", str(path), *extra])
    err = capsys.readouterr().err
    return rc, [line for line in err.splitlines() if line]


def test_the_example_validates(capsys):
    rc = main(["check-config", "--allow-missing-ports", str(EXAMPLE)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "ok: site 'shopfloor', 1 laser(s), 1 object(s), 3 component(s)" in out.out


def test_the_example_with_real_ports_validates_without_warnings(tmp_path, capsys):
    rc, lines = check(tmp_path, example_doc(tmp_path), capsys)
    assert rc == 0 and lines == []


def _set(doc: dict, dotted: str, value: object) -> None:
    *parents, last = dotted.split(".")
    d = doc
    for p in parents:
        d = d[int(p)] if isinstance(d, list) else d[p]
    key = int(last) if isinstance(d, list) else last
    if value is KeyError:
        del d[key]
    else:
        d[key] = value


CASES = [
    # (what to edit, value, the key named, words of the message)
    ("object.0.magnetic.adresses", [1, 2], "object[0].magnetic.adresses", "unknown key"),
    ("site.name", KeyError, "site.name", "missing key"),
    ("laser.0.baud", "fast", "laser[0].baud", "115200"),
    ("laser.0.latency_ms", -1.0, "laser[0].latency_ms", "greater than or equal to 0"),
    ("laser.0.port", "/nonexistent/ttyUSB9", "laser[0].port", "does not exist"),
    ("object.0.calibration", "nope.toml", "object[0].calibration", "does not exist"),
    # a path that exists but is no tty: pyserial's ioctl fails on it at every retry
    ("laser.0.port", "/etc/hostname", "laser[0].port", "is a file, not a serial device"),
    ("object.0.magnetic.port", "/tmp", "object[0].magnetic.port", "is a folder, not a serial"),
    (
        "object.0.magnetic.addresses",
        [1, 2, 2, 3],
        "object[0].magnetic.addresses",
        "duplicate receiver address 2",
    ),
    ("object.0.fixture.pt_ids", [1, 2], "object[0].fixture.pt_ids", "at least 3 PTs"),
    ("object.0.component.0.address", 1, "object[0].component[0].address", "reference receiver"),
    ("object.0.lasers", ["laser", "far"], "object[0].lasers[1]", "unknown laser 'far'"),
    ("object.0.magnetic.reference_address", 4, "object[0].magnetic.reference_address", "not in"),
    ("object.0.component.1.address", 2, "object[0].component", "two components"),
    ("site.name", "shop floor", "site.name", "pattern"),
    ("output.encoding", "xml", "output.encoding", "'json' or 'binary'"),
    ("output.ros2.style", "dds", "output.ros2.style", "'rmw_zenoh' or 'bridge'"),
    (
        "laser.0.T_world_beacon.quaternion_wxyz",
        [1.0, 1.0, 0.0, 0.0],
        "laser[0].T_world_beacon.quaternion_wxyz",
        "norm is 1.41421, not 1",
    ),
    # TOML has nan and inf; no key means them (a NaN in a survey streamed and gave no pose)
    (
        "laser.0.T_world_beacon.translation_m",
        [math.nan, 0.0, 3.0],
        "laser[0].T_world_beacon.translation_m[0]",
        "finite number",
    ),
    ("estimator.max_bridge_s", math.inf, "estimator.max_bridge_s", "finite number"),
    ("object.0.fixture.pts_m.1", [0.1, math.inf, 0.0], "object[0].fixture.pts_m[1][1]", "finite"),
    (
        "estimator.distortion_zone.0.sigma_m",
        0.0,
        "estimator.distortion_zone[0].sigma_m",
        "greater than 0",
    ),
    (
        "estimator.distortion_zone.0.centre_m",
        [44.0, -8.6],
        "estimator.distortion_zone[0].centre_m",
        "at least 3",
    ),
    # a protocol Zenoh has not: found here, not when the daemon opens its session (exit 1 there,
    # which systemd's Restart=on-failure would repeat)
    ("zenoh.listen", ["tcpp/0.0.0.0:7447"], "zenoh.listen", "no protocol 'tcpp'"),
]


@pytest.mark.parametrize(("edit", "value", "key", "words"), CASES, ids=[c[0] for c in CASES])
def test_each_mistake_exits_2_naming_the_key(tmp_path, capsys, edit, value, key, words):
    doc = example_doc(tmp_path)
    _set(doc, edit, value)
    rc, lines = check(tmp_path, doc, capsys)
    assert rc == 2
    assert any(f"hybridd.toml: {key}" in line and words in line for line in lines), lines
    assert not any("Traceback" in line for line in lines)


def test_a_zenoh_file_zenoh_cannot_read_is_named(tmp_path, capsys):
    """Read by Zenoh itself, as the daemon will: bad JSON5, and a key Zenoh does not have."""
    doc = example_doc(tmp_path)
    doc["zenoh"]["config_file"] = "zenoh.json5"
    for text, words in (("{ this is : not json5", "expected array"),
                        ('{ mode: "peer", bogus: 3 }', "unknown field `bogus`")):  # fmt: skip
        (tmp_path / "zenoh.json5").write_text(text)
        rc, lines = check(tmp_path, doc, capsys)
        assert rc == 2
        (line,) = lines
        assert "hybridd.toml: zenoh.config_file:" in line and "not a Zenoh configuration" in line
        assert words in line and ".rs:" not in line  # one line, no Rust source location
    (tmp_path / "zenoh.json5").write_text('{ mode: "peer" }')
    assert check(tmp_path, doc, capsys) == (0, [])


def test_inline_X_instead_of_a_file_and_not_both(tmp_path, capsys):
    doc = example_doc(tmp_path)
    doc["object"][0]["X_fixture_refrx"] = {
        "translation_m": [0.0, 0.0, 0.0],
        "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0],
    }
    rc, lines = check(tmp_path, doc, capsys)
    assert rc == 2 and any("exactly one of calibration" in x for x in lines), lines
    del doc["object"][0]["calibration"]
    rc, lines = check(tmp_path, doc, capsys)
    assert rc == 0, lines


def test_every_problem_gets_its_own_line(tmp_path, capsys):
    doc = example_doc(tmp_path)
    doc["object"][0]["magnetic"]["addresses"] = [1, 2, 2, 3]
    doc["object"][0]["lasers"] = ["nope"]
    doc["object"][0]["calibration"] = "missing.toml"
    rc, lines = check(tmp_path, doc, capsys)
    assert rc == 2 and len(lines) == 3, lines


def test_missing_port_is_a_warning_with_allow_missing_ports(tmp_path, capsys):
    doc = example_doc(tmp_path)
    doc["laser"][0]["port"] = "/nonexistent/ttyUSB9"
    rc, lines = check(tmp_path, doc, capsys, "--allow-missing-ports")
    assert rc == 0
    assert len(lines) == 1 and lines[0].endswith(
        "hybridd.toml: laser[0].port: warning: port /nonexistent/ttyUSB9 does not exist yet; "
        "the daemon waits for it"
    ), lines


def test_a_repeated_name_is_named_where_it_repeats(tmp_path, capsys):
    doc = example_doc(tmp_path)
    twin = json.loads(json.dumps(doc["object"][0]))
    twin["magnetic"]["port"] = str(tmp_path / "magnetic2")
    twin["fixture"]["pt_ids"] = [p + 100 for p in twin["fixture"]["pt_ids"]]
    doc["object"].append(twin)
    rc, lines = check(tmp_path, doc, capsys, "--allow-missing-ports")
    name = doc["object"][0]["name"]
    assert rc == 2 and any(
        line.endswith(f"object[1].name: {name!r} is also object[0]'s name") for line in lines
    ), lines


def test_not_toml_and_no_file(tmp_path, capsys):
    rc, lines = check(tmp_path, "[site\nname = 1", capsys)
    assert rc == 2 and "hybridd.toml: (file): not valid TOML" in lines[0], lines
    assert "line 1, column 6" in lines[0]
    capsys.readouterr()
    assert main(["check-config", str(tmp_path / "absent.toml")]) == 2
    assert "absent.toml: (file): file does not exist" in capsys.readouterr().err


def test_a_bad_config_exits_2_as_a_process_without_traceback(tmp_path):
    doc = example_doc(tmp_path)
    doc["object"][0]["magnetic"]["addresses"] = [1, 2, 2]
    path = tmp_path / "hybridd.toml"
    path.write_text(dumps(doc))
    for cmd in (["check-config", str(path)], ["run", "--config", str(path)]):
        out = subprocess.run(
            [sys.executable, "-m", "hybridd", *cmd], capture_output=True, text=True, timeout=60
        )
        assert out.returncode == 2, out.stderr
        assert f"{path}: object[0].magnetic.addresses: duplicate receiver address 2" in out.stderr
        assert "Traceback" not in out.stderr


def test_config_schema_prints_the_json_schema(capsys):
    assert main(["config-schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert set(schema["required"]) == {"site", "laser", "object"}
    assert schema["$defs"]["Magnetic"]["additionalProperties"] is False
    assert "addresses" in schema["$defs"]["Magnetic"]["properties"]
    # the descriptions are the schema's documentation: every key has one
    tables = [schema, *schema["$defs"].values()]
    bare = [f"{t.get('title')}.{k}" for t in tables for k, v in t.get("properties", {}).items()
            if "description" not in v]  # fmt: skip
    assert bare == []


def _keys(model: type, prefix: str = "") -> list[str]:
    out = []
    for name, field in model.model_fields.items():
        out.append(name)
        ann = field.annotation
        for sub in getattr(ann, "__args__", ()) + (ann,):
            if isinstance(sub, type) and hasattr(sub, "model_fields"):
                out += _keys(sub)
    return out


def test_every_key_is_documented_in_the_example():
    text = EXAMPLE.read_text()
    missing = [
        k
        for k in set(_keys(HybriddConfig))
        if f"{k} =" not in text and f"[{k}]" not in text and f".{k}]" not in text
    ]
    assert missing == []


def test_tf_without_the_ros2_output_is_a_warning(tmp_path, capsys):
    doc = example_doc(tmp_path)
    doc.setdefault("output", {}).setdefault("ros2", {}).update(enabled=False, tf=True)
    rc, lines = check(tmp_path, doc, capsys)
    assert rc == 0 and any(
        line.endswith("output.ros2.tf: warning: has no effect: enabled is false") for line in lines
    ), lines
    doc["output"]["ros2"].update(enabled=True, frame_id="/world")
    rc, lines = check(tmp_path, doc, capsys)
    assert rc == 2 and any("output.ros2.frame_id: tf2 frame ids" in line for line in lines), lines


def test_a_magnetic_line_too_slow_for_its_slots_is_a_warning(tmp_path, capsys):
    doc = example_doc(tmp_path)
    doc["object"][0]["magnetic"]["baud"] = 19200  # 7.8 ms a record, in 5 ms slots
    rc, lines = check(tmp_path, doc, capsys)
    assert rc == 0 and any(
        "object[0].magnetic.baud: warning: a record takes 7.8 ms on the wire at 19200 baud" in line
        for line in lines
    ), lines
    doc["object"][0]["magnetic"]["baud"] = 38400  # 3.9 ms: fits
    _, lines = check(tmp_path, doc, capsys)
    assert not any("magnetic.baud" in line for line in lines), lines

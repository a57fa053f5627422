"""The pose payload, version 1: JSON by default, a compact binary encoding as an option.

JSON (`output.encoding = "json"`), one object, keys always present:

    {"v": 1, "site": str, "object": str, "component": str, "seq": int,
     "t_mono_ns": int,      # measurement instant, host CLOCK_MONOTONIC, ns
     "t_utc_ns": int,       # the same instant in UTC, ns since 1970 (see UtcClock)
     "pos_m": [x, y, z],    # world frame, metres
     "quat_wxyz": [w, x, y, z],   # orientation in the world frame, w >= 0
     "vel_m_s": [3], "angvel_rad_s": [3],   # world frame
     "cov": [36],           # 6x6 row-major: [rot_world_rad(3), pos_world_m(3)],
                            # rotation as a left (world) perturbation R = Exp(d) @ R_est
     "source": "laser" | "bridged" | "magnetic-only" | "stale",
     "bridged_ms": float | null,  # time since the laser last constrained the object
                                  # (0 while "laser"; null: the laser never has)
     "accuracy_ok": bool}         # predicted error within the component's limits

A number that is not finite (a filter gone wrong) is written as null: JSON
has no NaN.

Binary (`output.encoding = "binary"`), 196 bytes, little-endian, struct
`<BBBxQqq3d4d3f3ff21f`; site, object and component are in the key:

    off  type     field
      0  u8       version = 1 (a JSON payload starts with '{' = 0x7b instead)
      1  u8       source: 0 laser, 1 bridged, 2 magnetic-only, 3 stale
      2  u8       flags: bit 0 accuracy_ok
      3  pad
      4  u64      seq
     12  i64      t_mono_ns
     20  i64      t_utc_ns
     28  3 x f64  pos_m
     52  4 x f64  quat_wxyz
     84  3 x f32  vel_m_s
     96  3 x f32  angvel_rad_s
    108  f32      bridged_ms (NaN: the laser never has)
    112  21 x f32 cov, upper triangle row by row (c00 c01 .. c05 c11 .. c55)

`seq` counts the poses of one key from 0 at daemon start: a gap is a drop.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import orjson

from hybridd.fusion.observations import PoseEstimate
from hybridd.output.keys import split_pose_key

VERSION = 1
Encoding = Literal["json", "binary"]
SOURCES = ("laser", "bridged", "magnetic-only", "stale")
_SOURCE_CODE = {s: i for i, s in enumerate(SOURCES)}
BINARY = struct.Struct("<BBBxQqq3d4d3f3ff21f")
_TRIU = np.triu_indices(6)
assert BINARY.size == 196


class PayloadError(ValueError):
    """Bytes that are not a pose payload this version understands."""


@dataclass(slots=True)
class PoseMessage:
    """One published pose, as both encodings carry it."""

    site: str
    object: str
    component: str
    seq: int
    t_mono_ns: int
    t_utc_ns: int
    pos_m: list[float]
    quat_wxyz: list[float]
    vel_m_s: list[float]
    angvel_rad_s: list[float]
    cov: list[float]  # 36, row-major
    source: str
    bridged_ms: float | None
    accuracy_ok: bool
    v: int = field(default=VERSION)

    def to_dict(self) -> dict[str, object]:
        # by hand: dataclasses.asdict deep-copies every list, a third of the encoding's time
        return _document(
            self.v, self.site, self.object, self.component, self.seq, self.t_mono_ns,
            self.t_utc_ns, self.pos_m, self.quat_wxyz, self.vel_m_s, self.angvel_rad_s,
            self.cov, self.source, self.bridged_ms, self.accuracy_ok,
        )  # fmt: skip


def _document(
    v: int, site: str, obj: str, component: str, seq: int, t_mono_ns: int, t_utc_ns: int,
    pos_m: list[float], quat_wxyz: list[float], vel_m_s: list[float],
    angvel_rad_s: list[float], cov: list[float], source: str, bridged_ms: float | None,
    accuracy_ok: bool,
) -> dict[str, object]:  # fmt: skip
    """The JSON payload's document: the one place its keys and their order are written."""
    return {
        "v": v,
        "site": site,
        "object": obj,
        "component": component,
        "seq": seq,
        "t_mono_ns": t_mono_ns,
        "t_utc_ns": t_utc_ns,
        "pos_m": pos_m,
        "quat_wxyz": quat_wxyz,
        "vel_m_s": vel_m_s,
        "angvel_rad_s": angvel_rad_s,
        "cov": cov,
        "source": source,
        "bridged_ms": bridged_ms,
        "accuracy_ok": accuracy_ok,
    }


def _binary(
    source: str, accuracy_ok: bool, seq: int, t_mono_ns: int, t_utc_ns: int,
    pos_m: list[float], quat_wxyz: list[float], vel_m_s: list[float],
    angvel_rad_s: list[float], bridged_ms: float | None, cov_6x6: np.ndarray,
) -> bytes:  # fmt: skip
    """The binary payload: the one place its layout (`BINARY`) is filled."""
    return BINARY.pack(
        VERSION,
        _SOURCE_CODE[source],
        1 if accuracy_ok else 0,
        seq,
        t_mono_ns,
        t_utc_ns,
        *pos_m,
        *quat_wxyz,
        *vel_m_s,
        *angvel_rad_s,
        math.nan if bridged_ms is None else bridged_ms,
        *cov_6x6[_TRIU].tolist(),
    )


def quat_wxyz_from_matrix(R: np.ndarray) -> list[float]:
    """Unit quaternion (w >= 0) of a rotation matrix (Shepperd's method).

    Hand-written rather than scipy's Rotation because it runs once per
    published pose, where building a Rotation costs more than the rest; the
    nine elements come out in one `tolist()` (0.6 against 1.1 µs for nine
    `float(R[i, j])`, the same doubles).
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist()
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        n = -n
    return [w / n, x / n, y / n, z / n]


def message_of(p: PoseEstimate, site: str, seq: int, utc_offset_ns: int) -> PoseMessage:
    """The message for an estimate; `utc_offset_ns` maps monotonic to UTC."""
    bridged = None if math.isinf(p.bridged_ms) else float(p.bridged_ms)
    return PoseMessage(
        site=site,
        object=p.object,
        component=p.component,
        seq=seq,
        t_mono_ns=int(p.t_ns),
        t_utc_ns=int(p.t_ns) + utc_offset_ns,
        pos_m=p.p_world_m.tolist(),
        quat_wxyz=quat_wxyz_from_matrix(p.R_world),
        vel_m_s=p.v_world_m_s.tolist(),
        angvel_rad_s=p.w_world_rad_s.tolist(),
        cov=p.cov.ravel().tolist(),
        source=p.source,
        bridged_ms=bridged,
        accuracy_ok=bool(p.accuracy_ok),
    )


def encode(m: PoseMessage, encoding: Encoding) -> bytes:
    """JSON is compact, by orjson: 1 µs against json's 30 (the floats' text is the cost),
    and a NaN or an infinity written as null, valid JSON, where json would write NaN."""
    if encoding == "json":
        return orjson.dumps(m.to_dict())
    return _binary(
        m.source, m.accuracy_ok, m.seq, m.t_mono_ns, m.t_utc_ns, m.pos_m, m.quat_wxyz,
        m.vel_m_s, m.angvel_rad_s, m.bridged_ms, np.asarray(m.cov, float).reshape(6, 6),
    )  # fmt: skip


def encode_pose(
    p: PoseEstimate, site: str, seq: int, utc_offset_ns: int, encoding: Encoding
) -> bytes:
    """`encode(message_of(p, site, seq, utc_offset_ns), encoding)`, byte for byte, from the
    estimate straight: the publisher's path, once per pose, where building the message
    and then its dict cost a third of the encoding (8.0 against 5.9 µs for JSON)."""
    t_mono_ns = int(p.t_ns)
    t_utc_ns = t_mono_ns + utc_offset_ns
    bridged_ms = None if math.isinf(p.bridged_ms) else float(p.bridged_ms)
    pos_m, quat = p.p_world_m.tolist(), quat_wxyz_from_matrix(p.R_world)
    vel, angvel = p.v_world_m_s.tolist(), p.w_world_rad_s.tolist()
    ok = bool(p.accuracy_ok)
    if encoding == "json":
        doc = _document(
            VERSION, site, p.object, p.component, seq, t_mono_ns, t_utc_ns, pos_m, quat,
            vel, angvel, p.cov.ravel().tolist(), p.source, bridged_ms, ok,
        )  # fmt: skip
        return orjson.dumps(doc)
    return _binary(p.source, ok, seq, t_mono_ns, t_utc_ns, pos_m, quat, vel, angvel,
                   bridged_ms, p.cov)  # fmt: skip


def decode(payload: bytes, key: str = "") -> PoseMessage:
    """Either encoding (told apart by the first byte); the key names a binary pose."""
    if not payload:
        raise PayloadError("empty payload")
    if payload[:1] == b"{":
        try:
            d = json.loads(payload)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise PayloadError(f"not JSON: {exc}") from None
        if not isinstance(d, dict) or d.get("v") != VERSION:
            raise PayloadError(f"not a version {VERSION} pose")
        try:
            return PoseMessage(**d)
        except TypeError as exc:
            raise PayloadError(f"not a pose: {exc}") from None
    if payload[0] != VERSION:
        raise PayloadError(f"binary payload version {payload[0]}, this reader knows {VERSION}")
    if len(payload) != BINARY.size:
        raise PayloadError(f"binary payload of {len(payload)} bytes, expected {BINARY.size}")
    f = BINARY.unpack(payload)
    _, source, flags, seq, t_mono, t_utc = f[:6]
    if source >= len(SOURCES):
        raise PayloadError(f"unknown source code {source}")
    cov = np.zeros((6, 6))
    cov[_TRIU] = f[20:41]
    cov = cov + np.triu(cov, 1).T
    site, obj, comp = split_pose_key(key) or ("", "", "")
    bridged = f[19]
    return PoseMessage(
        site=site,
        object=obj,
        component=comp,
        seq=seq,
        t_mono_ns=t_mono,
        t_utc_ns=t_utc,
        pos_m=list(f[6:9]),
        quat_wxyz=list(f[9:13]),
        vel_m_s=list(f[13:16]),
        angvel_rad_s=list(f[16:19]),
        cov=cov.ravel().tolist(),
        source=SOURCES[source],
        bridged_ms=None if math.isnan(bridged) else bridged,
        accuracy_ok=bool(flags & 1),
    )

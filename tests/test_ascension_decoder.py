"""The Ascension decoder: golden vector, round trips, framing under corruption, time stamps.

Corruption tests stamp every chunk with `T0 + (offset of its end) * byte_ns`,
so a record's `t_rx_ns` tells exactly which bytes of the (corrupted) stream
it was decoded from; the test then checks that window against the original
stream. What the protocol guarantees, and so what is asserted:

- completeness: a record whose bytes arrive unchanged and contiguous, followed
  by the unchanged first byte of the next record, is always decoded exactly,
  at its place (whatever else is corrupted, whatever the chunking);
- framing: every emitted record is decoded from a window that starts with the
  only phasing byte in it (and ends in a configured address byte in group
  mode); no byte is used twice; the output is chunking-invariant;
- with isolated corruptions (3 clean records apart) of the detectable kinds
  (dropped byte, bit 7 set or cleared, inserted byte except those below) no
  emitted record is anything but an original record at its original place.
  Undetectable, hence excluded there and shown in their own tests: a bit flip
  in bits 0-6 (no checksum); a byte with bit 7 inserted right after a
  record's first byte (that is a substituted first byte); and, unless
  `strict`, a byte without bit 7 inserted inside a record while in sync when
  the displaced byte passes the address check (always, standalone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from hybridd.protocols.ascension import (
    INCH_M,
    AscensionDecoder,
    DataFormat,
    encode_record,
    unpack_word,
)
from hybridd.records import ExamineReply, MagneticRecord

BYTE_NS = 10
T0 = 1_000_000
GOLDEN = bytes.fromhex("e3110e77390420 2d0000202d000002".replace(" ", ""))
FORMATS = [DataFormat.POSITION_QUATERNION, DataFormat.POSITION_MATRIX, DataFormat.POSITION_ANGLES]
SETTINGS = settings(derandomize=True, max_examples=150, deadline=None, database=None)


# ---------------------------------------------------------------- helpers


@dataclass(frozen=True)
class Layout:
    fmt: DataFormat = DataFormat.POSITION_QUATERNION
    group: bool = True
    button: bool = False
    addresses: tuple[int, ...] = (1, 2, 3)
    scale: int = 36

    @property
    def size(self) -> int:
        return self.fmt.data_bytes + self.button + self.group

    def decoder(self, strict: bool = False) -> AscensionDecoder:
        return AscensionDecoder(
            group_mode=self.group,
            addresses=self.addresses if self.group else self.addresses[:1],
            data_format=self.fmt,
            button_mode=self.button,
            scale_inch=self.scale,
            byte_ns=BYTE_NS,
            strict=strict,
        )


def random_quat(rng: np.random.Generator) -> tuple[float, float, float, float]:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return tuple(float(c) for c in q)  # type: ignore[return-value]


def make_stream(layout: Layout, n: int, rng: np.random.Generator) -> list[bytes]:
    """n records of random poses (within full scale), cycling through the addresses."""
    full_m = layout.scale * INCH_M
    out = []
    for k in range(n):
        pos = tuple(float(v) for v in rng.uniform(-full_m, full_m, 3))
        addr = layout.addresses[k % len(layout.addresses)] if layout.group else None
        button = int(rng.integers(0, 128)) if layout.button else None
        out.append(
            encode_record(
                layout.fmt, pos, random_quat(rng), scale_inch=layout.scale, button=button,
                address=addr,
            )
        )  # fmt: skip
    return out


def ref_decode(rec: bytes, layout: Layout) -> tuple[int, tuple, tuple, int | None]:
    """An independent, slow decoding of one record: (address, pos_m, quat_wxyz, button)."""
    n = layout.fmt.words
    w = [unpack_word(rec[2 * k], rec[2 * k + 1]) for k in range(n)]
    pos = tuple(v * layout.scale / 32768 * INCH_M for v in w[:3])
    if layout.fmt == DataFormat.POSITION_QUATERNION:
        q = np.array(w[3:7]) / 32768
        quat = (q[0], -q[1], -q[2], -q[3])
    elif layout.fmt == DataFormat.POSITION_MATRIX:
        M = np.array(w[3:12], float).reshape(3, 3, order="F") / 32768
        quat = tuple(Rotation.from_matrix(M.T).as_quat(scalar_first=True))
    else:
        az, el, roll = (v * 180 / 32768 for v in w[3:6])
        R = Rotation.from_euler("ZYX", [az, el, roll], degrees=True)
        quat = tuple(R.as_quat(scalar_first=True))
    button = rec[2 * n] if layout.button else None
    address = rec[-1] if layout.group else (layout.addresses[0] if layout.addresses else 0)
    return address, pos, quat, button


def angle_between(q1, q2) -> float:
    d = abs(float(np.dot(np.asarray(q1) / np.linalg.norm(q1), np.asarray(q2) / np.linalg.norm(q2))))
    return 2 * math.acos(min(1.0, d))


def assert_same_record(got: MagneticRecord, rec: bytes, layout: Layout, valid: bool = True) -> None:
    """`got` is what `rec` decodes to: exactly as a fresh decoder reads `rec` alone,
    and as the slow reference reads it (for a matrix only if `valid`: a corrupted
    matrix is far from a rotation, and projections onto one differ)."""
    alone = layout.decoder()
    alone.receive_data(rec, got.t_rx_ns)
    assert alone.drain() == [got]
    if layout.fmt == DataFormat.POSITION_MATRIX and not valid:
        return
    address, pos, quat, button = ref_decode(rec, layout)
    assert got.address == address
    assert got.button == button
    assert got.pos_m == pytest.approx(pos, abs=1e-12)
    if layout.fmt == DataFormat.POSITION_QUATERNION:
        assert got.quat_wxyz == pytest.approx(quat, abs=1e-12)
    else:  # the wire matrix is not quite orthonormal: projections differ a little
        assert angle_between(got.quat_wxyz, quat) < 5e-4
        assert abs(np.linalg.norm(got.quat_wxyz) - 1) < 1e-12


def window_ok(window: bytes, layout: Layout) -> bool:
    return (
        len(window) == layout.size
        and window[0] >= 0x80
        and all(b < 0x80 for b in window[1:])
        and (not layout.group or window[-1] in layout.addresses)
    )


@dataclass
class Corrupted:
    """A corrupted copy of a stream and, per byte, where it came from."""

    data: bytearray = field(default_factory=bytearray)
    origin: list[int] = field(default_factory=list)  # index in the original, -1 if inserted
    changed: list[bool] = field(default_factory=list)

    def add(self, b: int, origin: int, changed: bool) -> None:
        self.data.append(b)
        self.origin.append(origin)
        self.changed.append(changed)


def corrupt(original: bytes, events: dict[int, list[tuple[str, int]]]) -> Corrupted:
    """Apply events keyed by original index: ("insert", byte) before it, ("drop", 0),
    ("xor", mask). Index len(original) takes inserts at the end."""
    out = Corrupted()
    for i in range(len(original) + 1):
        ops = events.get(i, [])
        for op, v in ops:
            if op == "insert":
                out.add(v, -1, True)
        if i == len(original):
            break
        b = original[i]
        if any(op == "drop" for op, _ in ops):
            continue
        changed = False
        for op, v in ops:
            if op == "xor":
                b ^= v
                changed = True
        out.add(b, i, changed)
    return out


def feed(dec: AscensionDecoder, data: bytes, cuts: list[int]) -> list:
    """Feed `data` cut at `cuts`, each chunk stamped T0 + (its end offset) * BYTE_NS."""
    events = []
    last = 0
    for c in [*sorted(set(cuts)), len(data)]:
        if c <= last or c > len(data):
            continue
        dec.receive_data(bytes(data[last:c]), T0 + c * BYTE_NS)
        events += dec.drain()
        last = c
    return events


def random_cuts(rng: np.random.Generator, n: int, mean: float) -> list[int]:
    k = max(1, int(n / mean))
    return sorted(int(x) for x in rng.integers(1, max(2, n), k))


def check_decoding(records, c: Corrupted, originals: list[bytes], layout: Layout, dec) -> dict:
    """Assert the framing guarantees; return {"false": n, "genuine": n} for more checks."""
    L = layout.size
    starts = [k * L for k in range(len(originals))]
    start_index = {s: k for k, s in enumerate(starts)}
    data = bytes(c.data)
    emitted_at: dict[int, MagneticRecord] = {}
    last_end = -1
    n_false = 0
    for r in records:
        e = (r.t_rx_ns - T0) // BYTE_NS - 1  # index of the record's last byte
        assert (r.t_rx_ns - T0) % BYTE_NS == 0
        s = e - L + 1
        assert s > last_end, "a byte was read into two records"
        last_end = e
        window = data[s : e + 1]
        assert window_ok(window, layout), window.hex(" ")
        o = c.origin[s : e + 1]
        genuine = (
            o[0] in start_index
            and o == list(range(o[0], o[0] + L))
            and not any(c.changed[s : e + 1])
        )
        assert_same_record(r, window, layout, valid=genuine)
        if genuine:
            emitted_at[s] = r
        else:
            n_false += 1
    # completeness: every clean record, followed by the clean first byte of the next one
    for k, s0 in enumerate(starts[:-1]):
        try:
            p = c.origin.index(s0)
        except ValueError:
            continue
        if p + L >= len(data):
            continue
        if c.origin[p : p + L + 1] == list(range(s0, s0 + L + 1)) and not any(
            c.changed[p : p + L + 1]
        ):
            assert p in emitted_at, f"clean record {k} at {p} was not decoded"
    counters = dec.counters
    assert counters.malformed == 0
    assert counters.bytes == len(data)
    assert counters.records == len(records)
    assert counters.discarded_bytes + counters.records * L + dec.buffered_bytes == len(data)
    return {"false": n_false, "genuine": len(emitted_at)}


# ---------------------------------------------------------------- golden vector


def test_golden_vector_decodes_as_in_the_spec():
    dec = AscensionDecoder(group_mode=True, addresses=[2])
    dec.receive_data(GOLDEN, 123_456)
    (r,) = dec.drain()
    assert isinstance(r, MagneticRecord)
    assert r.address == 2
    assert r.button is None
    assert r.t_rx_ns == 123_456
    inches = [v / INCH_M for v in r.pos_m]
    assert inches == pytest.approx([9.9976, -5.0010, 2.5005], abs=5e-5)
    # wire q = (0.70703, 0, 0.70703, 0); the record carries its conjugate
    assert r.quat_wxyz == pytest.approx((0.70703, 0, -0.70703, 0), abs=1e-5)
    assert dec.counters.records == 1
    assert dec.counters.discarded_bytes == 0


def test_golden_vector_encodes_back_to_the_same_bytes():
    pos_in = (10 * INCH_M, -5 * INCH_M, 2.5 * INCH_M)
    q = (0.7071, 0.0, -0.7071, 0.0)  # receiver in transmitter: conjugate of the wire's
    assert encode_record(DataFormat.POSITION_QUATERNION, pos_in, q, address=2) == GOLDEN
    dec = AscensionDecoder(group_mode=True, addresses=[2])
    dec.receive_data(GOLDEN, 0)
    (r,) = dec.drain()
    again = encode_record(DataFormat.POSITION_QUATERNION, r.pos_m, r.quat_wxyz, address=2)
    assert again == GOLDEN


def test_standalone_records_carry_the_configured_address():
    rec = GOLDEN[:-1]  # the same record without the group-mode address byte
    for addresses, expect in (((), 0), ((5,), 5)):
        dec = AscensionDecoder(group_mode=False, addresses=addresses)
        dec.receive_data(rec * 3, 0)
        got = dec.drain()
        assert [r.address for r in got] == [expect] * 3
        assert dec.counters.discarded_bytes == 0


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("fmt", FORMATS, ids=lambda f: f.name)
@pytest.mark.parametrize("group", [True, False], ids=["group", "standalone"])
@pytest.mark.parametrize("button", [False, True], ids=["nobutton", "button"])
@pytest.mark.parametrize("scale", [36, 72, 144])
def test_encode_decode_round_trip(fmt, group, button, scale):
    # a seed per case that is the same in every run (hash() of a str or enum is salted)
    rng = np.random.default_rng([int(fmt), group, button, scale])
    layout = Layout(fmt, group, button, (1, 7, 30, 126) if group else (4,), scale)
    full_m = scale * INCH_M
    n = 300
    pos = rng.uniform(-full_m, full_m * 32767 / 32768, (n, 3))
    pos[:6] = [[-full_m] * 3, [full_m * 0.99996] * 3, [0, 0, 0], [full_m / 2, -full_m / 3, 0],
               [-full_m, full_m * 0.99996, 1e-9], [1e-6, -1e-6, 0]]  # fmt: skip
    quats = [random_quat(rng) for _ in range(n)]
    quats[:4] = [(1, 0, 0, 0), (0, 1, 0, 0), (-0.5, 0.5, -0.5, 0.5), (0, 0, 0, -1)]
    buttons = rng.integers(0, 128, n)
    addrs = [layout.addresses[k % len(layout.addresses)] for k in range(n)]
    stream = b"".join(
        encode_record(
            fmt, pos[k], quats[k], scale_inch=scale,
            button=int(buttons[k]) if button else None, address=addrs[k] if group else None,
        )
        for k in range(n)
    )  # fmt: skip
    assert len(stream) == n * layout.size
    dec = layout.decoder()
    dec.receive_data(stream, 0)
    got = dec.drain()
    assert len(got) == n
    lsb_m = scale * INCH_M / 32768
    for k, r in enumerate(got):
        assert r.address == (addrs[k] if group else 4)
        assert r.button == (int(buttons[k]) if button else None)
        # round to a count, then the low 2 bits drop: within 4 counts below, half above
        err = np.asarray(r.pos_m) - pos[k]
        assert np.all(err <= 0.5 * lsb_m + 1e-12) and np.all(err >= -3.5 * lsb_m - 1e-12)
        assert angle_between(r.quat_wxyz, quats[k]) < 1.5e-3
        if fmt == DataFormat.POSITION_QUATERNION:  # the sign goes through unchanged
            assert r.quat_wxyz == pytest.approx(quats[k], abs=5 / 32768)
    assert dec.counters.discarded_bytes == 0


def test_positions_beyond_full_scale_saturate():
    big = 100 * INCH_M  # beyond 72 inch full scale
    rec = encode_record(DataFormat.POSITION_QUATERNION, (big, -big, 0), (1, 0, 0, 0), scale_inch=72)
    dec = AscensionDecoder(scale_inch=72)
    dec.receive_data(rec, 0)
    (r,) = dec.drain()
    assert r.pos_m[0] == pytest.approx(72 * INCH_M, rel=2e-4)  # 32764 counts, not a wrap
    assert r.pos_m[1] == pytest.approx(-72 * INCH_M)
    assert r.quat_wxyz == pytest.approx((32764 / 32768, 0, 0, 0))


def test_scale_can_be_changed_on_the_fly():
    dec = AscensionDecoder(group_mode=True, addresses=[2])
    dec.scale_inch = 72
    dec.receive_data(GOLDEN, 0)
    (r,) = dec.drain()
    assert r.pos_m[0] / INCH_M == pytest.approx(2 * 9.99756, abs=1e-4)
    with pytest.raises(ValueError):
        dec.scale_inch = 48


def test_orientation_conventions_for_matrix_and_angles():
    """The same receiver orientation in all three formats decodes to the same quaternion."""
    R = Rotation.from_euler("ZYX", [30, -20, 75], degrees=True)  # receiver in transmitter
    q = tuple(R.as_quat(scalar_first=True))
    got = {}
    for fmt in FORMATS:
        dec = AscensionDecoder(data_format=fmt)
        dec.receive_data(encode_record(fmt, (0, 0, 0), q), 0)
        (r,) = dec.drain()
        got[fmt] = r.quat_wxyz
        assert angle_between(r.quat_wxyz, q) < 1e-3
    # And the wire words themselves follow the spec's conventions:
    from hybridd.protocols.ascension import record_words

    words = record_words(DataFormat.POSITION_ANGLES, (0, 0, 0), q)
    assert [w * 180 / 32768 for w in words[3:]] == pytest.approx([30, -20, 75], abs=0.01)
    words = record_words(DataFormat.POSITION_MATRIX, (0, 0, 0), q)
    M = np.array(words[3:], float).reshape(3, 3, order="F") / 32768  # m11, m21, m31, m12, ...
    assert np.allclose(M, R.as_matrix().T, atol=1e-4)  # M rotates tx vectors into rx
    words = record_words(DataFormat.POSITION_QUATERNION, (0, 0, 0), q)
    wire = Rotation.from_quat(np.array(words[3:], float) / 32768, scalar_first=True)
    assert wire.as_matrix() == pytest.approx(M, abs=1e-3)


# ---------------------------------------------------------------- time stamps


def test_records_are_back_dated_by_the_bytes_after_them():
    rec = [GOLDEN] * 3
    data = b"".join(rec)
    dec = AscensionDecoder(group_mode=True, addresses=[2], byte_ns=10)
    dec.receive_data(data[:10], 1000)  # first 10 bytes of record 0
    assert dec.drain() == []
    dec.receive_data(data[10:33], 5000)  # rest of 0, all of 1, 3 bytes of 2
    r0, r1 = dec.drain()
    assert r0.t_rx_ns == 5000 - 18 * 10  # 18 bytes of that chunk follow its last byte
    assert r1.t_rx_ns == 5000 - 3 * 10
    dec.receive_data(data[33:], 9000)
    (r2,) = dec.drain()
    assert r2.t_rx_ns == 9000


def test_held_record_keeps_the_time_of_its_own_last_byte():
    """Out of sync, a record waits for the next phasing byte but keeps its own time."""
    dec = AscensionDecoder(group_mode=True, addresses=[2], byte_ns=10)
    dec.receive_data(b"\x01\x02" + GOLDEN, 1000)  # garbage first: out of sync
    assert dec.drain() == []
    dec.receive_data(GOLDEN[:1], 9000)
    (r,) = dec.drain()
    assert r.t_rx_ns == 1000
    assert dec.counters.phase_errors == 1 and dec.counters.discarded_bytes == 2
    dec.receive_data(GOLDEN[1:], 9500)  # in sync now: no wait
    (r,) = dec.drain()
    assert r.t_rx_ns == 9500


def test_strict_mode_waits_for_every_confirmation():
    dec = AscensionDecoder(group_mode=True, addresses=[2], strict=True)
    dec.receive_data(GOLDEN * 2, 0)
    assert len(dec.drain()) == 1
    dec.receive_data(GOLDEN[:1], 0)
    assert len(dec.drain()) == 1


# ---------------------------------------------------------------- chunking


@SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    fmt=st.sampled_from(FORMATS),
    group=st.booleans(),
    button=st.booleans(),
    strict=st.booleans(),
    mean_chunk=st.sampled_from([1, 3, 15, 64, 1000]),
    noise=st.sampled_from([0.0, 0.01, 0.05]),
)
def test_any_chunking_gives_the_same_records_and_counters(
    seed, fmt, group, button, strict, mean_chunk, noise
):
    rng = np.random.default_rng(seed)
    layout = Layout(fmt, group, button)
    original = b"".join(make_stream(layout, 40, rng))
    events: dict[int, list[tuple[str, int]]] = {}
    for i in np.flatnonzero(rng.random(len(original)) < noise):
        kind = int(rng.integers(0, 3))
        if kind == 0:
            events[int(i)] = [("insert", int(rng.integers(0, 256)))]
        elif kind == 1:
            events[int(i)] = [("drop", 0)]
        else:
            events[int(i)] = [("xor", 1 << int(rng.integers(0, 8)))]
    data = bytes(corrupt(original, events).data)
    whole = layout.decoder(strict)
    ref = feed(whole, data, [])
    chunked = layout.decoder(strict)
    got = feed(chunked, data, random_cuts(rng, len(data), mean_chunk))
    assert got == ref
    assert chunked.counters == whole.counters
    if noise == 0.0:
        assert len(ref) == 40 - (1 if strict else 0)  # strict holds the last one


# ---------------------------------------------------------------- corruption


def _isolated_events(rng, layout: Layout, n: int, strict: bool) -> dict[int, list[tuple[str, int]]]:
    """Detectable corruptions, each in its own record, 3 clean records apart."""
    L = layout.size
    events: dict[int, list[tuple[str, int]]] = {}
    k = 1 + int(rng.integers(0, 3))
    while k < n - 3:
        s = k * L
        kind = rng.choice(["drop", "set7", "clear7", "insert7", "insert0"])
        if kind == "drop":
            events[s + int(rng.integers(0, L))] = [("drop", 0)]
        elif kind == "set7":
            events[s + int(rng.integers(1, L))] = [("xor", 0x80)]
        elif kind == "clear7":
            events[s] = [("xor", 0x80)]
        elif kind == "insert7":  # not right after the first byte: that one is undetectable
            j = int(rng.choice([0, *range(2, L + 1)]))
            events[s + j] = [("insert", 0x80 | int(rng.integers(0, 128)))]
        else:  # inside a record only strict mode sees it
            j = int(rng.integers(0, L + 1)) if strict else int(rng.choice([0, L]))
            events[s + j] = [("insert", int(rng.integers(0, 128)))]
        k += 3 + int(rng.integers(0, 3))
    return events


@SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    fmt=st.sampled_from(FORMATS),
    group=st.booleans(),
    button=st.booleans(),
    strict=st.booleans(),
)
def test_isolated_detectable_corruption_never_yields_a_false_record(
    seed, fmt, group, button, strict
):
    rng = np.random.default_rng(seed)
    layout = Layout(fmt, group, button)
    n = 60
    originals = make_stream(layout, n, rng)
    events = _isolated_events(rng, layout, n, strict)
    c = corrupt(b"".join(originals), events)
    dec = layout.decoder(strict)
    records = feed(dec, c.data, random_cuts(rng, len(c.data), 7))
    result = check_decoding(records, c, originals, layout, dec)
    assert result["false"] == 0
    errors = dec.counters.phase_errors + dec.counters.address_errors
    assert errors >= len(events)
    assert result["genuine"] >= n - 2 * len(events) - 1
    if events:
        assert dec.counters.discarded_bytes > 0
        assert dec.counters.resyncs >= 1


@SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    fmt=st.sampled_from(FORMATS),
    group=st.booleans(),
    button=st.booleans(),
    strict=st.booleans(),
    p=st.sampled_from([0.002, 0.02, 0.1]),
    garbage=st.booleans(),
    truncate=st.booleans(),
)
def test_arbitrary_corruption_keeps_every_clean_record(
    seed, fmt, group, button, strict, p, garbage, truncate
):
    """Line noise of any kind and density: no exception, every clean record decoded,
    every emitted record decoded from a well-framed window, no byte used twice."""
    rng = np.random.default_rng(seed)
    layout = Layout(fmt, group, button)
    n = 50
    originals = make_stream(layout, n, rng)
    original = b"".join(originals)
    events: dict[int, list[tuple[str, int]]] = {}
    for i in range(len(original) + 1):
        ops: list[tuple[str, int]] = []
        if rng.random() < p:
            ops += [("insert", int(b)) for b in rng.integers(0, 256, int(rng.integers(1, 9)))]
        if garbage and rng.random() < 0.01:
            ops += [("insert", int(b)) for b in rng.integers(0, 256, int(rng.integers(20, 80)))]
        if i < len(original):
            if rng.random() < p:
                ops.append(("drop", 0))
            if rng.random() < p:
                ops.append(("xor", 1 << int(rng.integers(0, 8))))
        if ops:
            events[i] = ops
    c = corrupt(original, events)
    if truncate:
        cut = int(rng.integers(0, len(c.data)))
        c = Corrupted(c.data[:cut], c.origin[:cut], c.changed[:cut])
    dec = layout.decoder(strict)
    records = feed(dec, c.data, random_cuts(rng, len(c.data), 9))
    check_decoding(records, c, originals, layout, dec)


def test_garbage_of_every_byte_value_never_raises():
    rng = np.random.default_rng(7)
    for layout in (Layout(), Layout(group=False), Layout(DataFormat.POSITION_MATRIX, button=True)):
        dec = layout.decoder()
        for _ in range(200):
            n = int(rng.integers(0, 300))
            dec.receive_data(rng.integers(0, 256, n, dtype=np.uint8).tobytes(), 0)
        dec.drain()
        assert dec.counters.malformed == 0
        c = dec.counters
        assert c.discarded_bytes + c.records * layout.size + dec.buffered_bytes == c.bytes


def test_a_good_record_right_after_garbage_is_kept():
    good = GOLDEN
    dec = AscensionDecoder(group_mode=True, addresses=[2])
    dec.receive_data(b"\x85\x01\x02" + good + good, 0)  # a phasing byte starting nothing
    got = dec.drain()
    assert len(got) == 2
    assert dec.counters.discarded_bytes == 3
    assert dec.counters.phase_errors == 1
    assert dec.counters.resyncs == 1


def test_wrong_address_is_an_address_error():
    bad = GOLDEN[:-1] + b"\x09"  # address 9 is not configured
    dec = AscensionDecoder(group_mode=True, addresses=[2])
    dec.receive_data(GOLDEN + bad + GOLDEN + GOLDEN, 0)
    got = dec.drain()
    assert len(got) == 3
    assert dec.counters.address_errors == 1
    assert dec.counters.discarded_bytes == 15


def test_clear_bytes_split_over_chunks_are_one_error():
    dec = AscensionDecoder(group_mode=True, addresses=[2])
    dec.receive_data(b"\x01\x02", 0)
    dec.receive_data(b"\x03\x04", 0)
    dec.receive_data(GOLDEN + GOLDEN, 0)
    assert len(dec.drain()) == 2
    assert dec.counters.phase_errors == 1
    assert dec.counters.discarded_bytes == 4


def test_undetectable_bit7_insert_after_the_first_byte_substitutes_it():
    """A byte with bit 7 right after a phasing byte reads as that record's first byte."""
    stream = GOLDEN + b"\xc5" + GOLDEN[1:] + GOLDEN + GOLDEN
    for strict in (False, True):
        dec = AscensionDecoder(group_mode=True, addresses=[2], strict=strict)
        dec.receive_data(GOLDEN + b"\xe3\xc5" + GOLDEN[1:] + GOLDEN + GOLDEN, 0)
        got = dec.drain()
        assert len(got) == 4 - strict  # strict holds the last
        ref = AscensionDecoder(group_mode=True, addresses=[2])
        ref.receive_data(stream, 0)
        assert [r.pos_m for r in got] == [r.pos_m for r in ref.drain()][: len(got)]


def test_insert_inside_a_record_in_sync_is_caught_only_when_strict():
    rec = GOLDEN[:-1]  # standalone: no address byte to check
    corrupted = rec[:5] + b"\x11" + rec[5:]
    for strict, expect_false in ((False, 1), (True, 0)):
        dec = AscensionDecoder(strict=strict)
        dec.receive_data(rec + rec + corrupted + rec + rec + rec, 0)
        got = dec.drain()
        ref = AscensionDecoder()
        ref.receive_data(rec, 0)
        (good,) = ref.drain()
        false = [r for r in got if r.pos_m != good.pos_m or r.quat_wxyz != good.quat_wxyz]
        assert len(false) == expect_false
        assert dec.counters.phase_errors >= 1


def test_group_mode_address_check_catches_most_inserts_in_sync():
    # The displaced byte (q3's high byte, 0) names no configured bird: caught.
    corrupted = GOLDEN[:5] + b"\x11" + GOLDEN[5:]
    dec = AscensionDecoder(group_mode=True, addresses=[2])
    dec.receive_data(GOLDEN + corrupted + GOLDEN + GOLDEN, 0)
    assert len(dec.drain()) == 3
    assert dec.counters.address_errors == 1


def test_undetectable_data_bit_flip_changes_only_that_record():
    flipped = bytearray(GOLDEN)
    flipped[3] ^= 0x04  # bit 2 of Y's high byte
    dec = AscensionDecoder(group_mode=True, addresses=[2])
    dec.receive_data(GOLDEN + bytes(flipped) + GOLDEN, 0)
    a, b, c = dec.drain()
    assert a.pos_m == c.pos_m and a.quat_wxyz == b.quat_wxyz == c.quat_wxyz
    assert b.pos_m != a.pos_m
    assert b.pos_m[0] == a.pos_m[0] and b.pos_m[2] == a.pos_m[2]
    assert dec.counters.discarded_bytes == 0


# ---------------------------------------------------------------- examine replies


def _reply(dec: AscensionDecoder, parameter: int, raw: bytes, n_bytes: int | None = None):
    dec.expect_reply(parameter, n_bytes)
    dec.receive_data(raw, 777)
    (r,) = dec.drain()
    assert isinstance(r, ExamineReply)
    assert r.parameter == parameter and r.raw == raw and r.t_rx_ns == 777
    return r.value


def test_examine_replies_decode_to_useful_values():
    from hybridd.protocols.ascension import BirdStatus, FlockUnitStatus

    dec = AscensionDecoder(group_mode=True, addresses=[1, 2])
    word = 0x8000 | 0x4000 | 0x1000 | (8 << 1) | 1
    v = _reply(dec, 0, bytes((word & 0xFF, word >> 8)))
    assert v == word
    st_ = BirdStatus.from_word(v)
    assert st_.master and st_.initialised and st_.running and st_.streaming
    assert not st_.error and not st_.sleeping
    assert st_.data_format == DataFormat.POSITION_QUATERNION
    assert st_.to_word() == word
    assert _reply(dec, 1, b"\x03\x43") == (3, 67)
    assert _reply(dec, 3, b"\x01\x00") == 1
    assert _reply(dec, 10, b"\x06") == 6
    assert _reply(dec, 15, b"MOTIONSTAR") == "MOTIONSTAR"
    assert _reply(dec, 15, b"6DFOB     ") == "6DFOB"
    assert _reply(dec, 16, b"\x0d\x03") == (13, 3)
    assert _reply(dec, 19, b"\x01") == 1
    assert _reply(dec, 19, b"3") == 3  # as an ASCII digit
    assert _reply(dec, 21, b"\x00") == 0
    assert _reply(dec, 35, b"\x01") == 1
    flock = bytes([0xE1, 0xE0, 0xA0] + [0] * 11)
    v = _reply(dec, 36, flock)
    assert v == tuple(flock)
    u = FlockUnitStatus.from_byte(v[0])
    assert u.accessible and u.running and u.has_receiver and not u.erc and u.transmitter_bits == 1
    assert not FlockUnitStatus.from_byte(v[2]).running
    assert FlockUnitStatus.from_byte(0xF1).to_byte() == 0xF1
    assert dec.counters.replies == 12
    assert dec.counters.records == 0


@pytest.mark.parametrize(
    "addressing,size", [("normal", 14), ("expanded", 30), ("super-expanded", 126)]
)
def test_flock_status_length_follows_the_addressing(addressing, size):
    dec = AscensionDecoder(group_mode=True, addresses=[1], addressing=addressing)
    dec.expect_reply(36)
    raw = bytes([0xE0] * size)
    dec.receive_data(raw[:5], 1)
    assert dec.drain() == []
    # a record follows at once (and the next one's first byte confirms it)
    dec.receive_data(raw[5:] + GOLDEN[:-1] + b"\x01" + b"\xe3", 2)
    reply, rec = dec.drain()
    assert isinstance(reply, ExamineReply) and len(reply.value) == size
    assert reply.t_rx_ns == 2 - 16 * dec.byte_ns
    assert isinstance(rec, MagneticRecord) and rec.address == 1


def test_replies_queue_in_order_and_may_hold_bit7_bytes():
    dec = AscensionDecoder(group_mode=True, addresses=[2], byte_ns=1)
    dec.expect_reply(0)
    dec.expect_reply(10)
    dec.receive_data(b"\xff", 10)
    dec.receive_data(b"\xf0\x0d" + GOLDEN + b"\xe3", 20)
    a, b, r = dec.drain()
    assert (a.parameter, a.value, a.t_rx_ns) == (0, 0xF0FF, 20 - 17)
    assert (b.parameter, b.value, b.t_rx_ns) == (10, 13, 20 - 16)
    assert isinstance(r, MagneticRecord) and r.t_rx_ns == 20 - 1
    assert dec.counters.discarded_bytes == 0


def test_reset_and_cancel_forget_what_was_pending():
    dec = AscensionDecoder(group_mode=True, addresses=[2])
    dec.expect_reply(15)
    assert dec.replies_pending == 1
    dec.cancel_replies()
    assert dec.replies_pending == 0
    dec.receive_data(GOLDEN[:7], 0)
    dec.expect_reply(10)
    dec.reset()
    assert dec.buffered_bytes == 0 and dec.replies_pending == 0
    dec.receive_data(GOLDEN + GOLDEN, 0)
    assert len(dec.drain()) == 2
    with pytest.raises(ValueError):
        dec.expect_reply(99)
    dec.expect_reply(99, 3)  # a length given by the caller is fine


def test_bad_configurations_are_refused():
    with pytest.raises(ValueError):
        AscensionDecoder(group_mode=True, addresses=[])
    with pytest.raises(ValueError):
        AscensionDecoder(group_mode=True, addresses=[0, 1])
    with pytest.raises(ValueError):
        AscensionDecoder(group_mode=False, addresses=[1, 2])
    with pytest.raises(ValueError):
        AscensionDecoder(data_format=DataFormat.POSITION)
    with pytest.raises(ValueError):
        AscensionDecoder(addressing="huge")


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), per_read=st.sampled_from([1, 2, 3]), noise=st.booleans())
def test_record_aligned_reads_decode_like_one_chunk(seed, per_read, noise):
    """Reads of whole records (a paced line's usual case) take a shortcut: same result."""
    rng = np.random.default_rng(seed)
    layout = Layout()
    recs = make_stream(layout, 30, rng)
    if noise:
        k = int(rng.integers(0, 30))
        recs[k] = recs[k][:7] + recs[k][8:]  # a dropped byte
    data = b"".join(recs)
    whole = layout.decoder()
    ref = feed(whole, data, [])
    aligned = layout.decoder()
    cuts, pos = [], 0
    for k in range(0, 30, per_read):
        pos += sum(len(r) for r in recs[k : k + per_read])
        cuts.append(pos)
    assert feed(aligned, data, cuts) == ref
    assert aligned.counters == whole.counters


@settings(derandomize=True, max_examples=150, deadline=None, database=None)
@given(
    chunks=st.lists(st.binary(max_size=40), max_size=12),
    group=st.booleans(),
    strict=st.booleans(),
)
def test_any_bytes_at_all_never_raise(chunks, group, strict):
    dec = Layout(group=group).decoder(strict)
    for k, chunk in enumerate(chunks):
        dec.receive_data(chunk, k)
    dec.drain()
    c = dec.counters
    assert c.malformed == 0
    assert c.discarded_bytes + c.records * dec.record_size + dec.buffered_bytes == c.bytes

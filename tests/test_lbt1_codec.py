"""LBT-1 encoders and decoder together: worked examples, round trips, corruption.

The corruption properties build a stream of valid sentences, damage some of
them, put garbage between them and cut the result into random chunks. The
oracle: every sentence left untouched is decoded exactly as a clean decoder
decodes the untouched sentences alone, with `t_rx_ns` back-dated to the
arrival of its own `\\n`; nothing else is emitted; nothing raises; the byte
counters add up. A damaged sentence could in principle still carry a valid
CRC-16 (about 1 in 65536 for a dropped byte): the generator rejects such
examples explicitly (none occurs with the fixed seeds) instead of letting
the test depend on luck.
"""

from __future__ import annotations

import dataclasses
import itertools
import re

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hybridd.protocols.lbt1 import (
    CMD_CLOCK_RESET,
    CMD_INFO,
    CMD_START,
    CMD_STOP,
    LaserDecoder,
    build_sentence,
    encode_ack,
    encode_command,
    encode_err,
    encode_info,
    encode_nak,
    encode_pos,
    unframe,
)
from hybridd.protocols.lbt1.sentences import MAX_SENTENCE_BYTES, U32_MAX
from hybridd.records import LaserAck, LaserCycle, LaserError, LaserInfo, LaserNak

BYTE_NS = 86806
T0_NS = 5_000_000_000
QUANTUM_M = 0.005e-3  # half of the wire's 0.01 mm step
FAST = settings(
    max_examples=150,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

EXAMPLE_POS = (
    b"$LBPOS,1042,22924000,3,1,V,10234.50,-2210.04,1712.33,"
    b"2,V,10301.12,-2188.90,1715.02,3,A,,,*B668\r\n"
)


def decode_all(data: bytes, t_rx_ns: int = 0) -> tuple[list, LaserDecoder]:
    decoder = LaserDecoder(byte_ns=BYTE_NS)
    decoder.receive_data(data, t_rx_ns)
    return decoder.drain(), decoder


# ---------------------------------------------------------------- worked examples


@pytest.mark.parametrize(
    ("encoded", "wire"),
    [
        (CMD_INFO, b"$LBCMD,INFO*8E88\r\n"),
        (CMD_START, b"$LBCMD,START*2370\r\n"),
        (CMD_STOP, b"$LBCMD,STOP*2060\r\n"),
        (CMD_CLOCK_RESET, b"$LBCMD,CLOCK,0*B5AE\r\n"),
        (encode_command("CLOCK", "0"), b"$LBCMD,CLOCK,0*B5AE\r\n"),
        (build_sentence("LBCMD", ["INFO"]), b"$LBCMD,INFO*8E88\r\n"),
        (encode_ack("START"), b"$LBACK,START*F1EF\r\n"),
    ],
)
def test_worked_examples_byte_exact(encoded, wire):
    assert encoded == wire


def test_lbpos_worked_example_encodes_byte_exact():
    fixes = [
        (1, "V", (10.2345, -2.21004, 1.71233)),
        (2, "V", (10.30112, -2.18890, 1.71502)),
        (3, "A", None),
    ]
    assert encode_pos(1042, 22924000, fixes) == EXAMPLE_POS


def test_lbpos_worked_example_decodes():
    [cycle], decoder = decode_all(EXAMPLE_POS, t_rx_ns=123)
    assert isinstance(cycle, LaserCycle)
    assert (cycle.seq, cycle.t_us, cycle.t_device_us, cycle.lost_cycles) == (
        1042,
        22924000,
        22924000,
        0,
    )
    assert cycle.t_rx_ns == 123
    assert [(f.pt_id, f.status) for f in cycle.fixes] == [(1, "V"), (2, "V"), (3, "A")]
    assert cycle.fixes[0].pos_m == pytest.approx((10.2345, -2.21004, 1.71233), abs=1e-12)
    assert cycle.fixes[1].pos_m == pytest.approx((10.30112, -2.18890, 1.71502), abs=1e-12)
    assert cycle.fixes[2].pos_m is None
    assert decoder.counters.records == 1
    assert decoder.counters.discarded_bytes == 0
    # decode → encode gives the same bytes back
    assert encode_pos(cycle.seq, cycle.t_us, cycle.fixes) == EXAMPLE_POS


def test_reply_sentences_decode():
    wire = (
        encode_info("LBT-1", "SN 42", "2.3.1", 2, 22000)
        + encode_ack("STOP")
        + encode_nak("", 2)
        + encode_nak("FOO", 1)
        + encode_err(3, "overrun, 2 cycles dropped")
    )
    events, decoder = decode_all(wire)
    assert [dataclasses.replace(e, t_rx_ns=0) for e in events] == [
        LaserInfo("LBT-1", "SN 42", "2.3.1", 2, 22000, 0),
        LaserAck("STOP", 0),
        LaserNak("", 2, 0),
        LaserNak("FOO", 1, 0),
        LaserError(3, "overrun, 2 cycles dropped", 0),
    ]
    assert decoder.counters.replies == 5
    assert decoder.counters.device_errors == 1
    assert decoder.counters.records == 0


def test_encoders_refuse_what_the_wire_cannot_carry():
    with pytest.raises(ValueError):
        encode_pos(U32_MAX + 1, 0, [])
    with pytest.raises(ValueError):
        encode_pos(0, -1, [])
    with pytest.raises(ValueError):
        encode_pos(0, 0, [(i, "N", None) for i in range(1, 18)])  # 17 groups
    with pytest.raises(ValueError):
        encode_pos(0, 0, [(2, "N", None), (1, "N", None)])  # not ascending
    with pytest.raises(ValueError):
        encode_pos(0, 0, [(65, "N", None)])
    with pytest.raises(ValueError):
        encode_pos(0, 0, [(1, "V", None)])  # V without position
    with pytest.raises(ValueError):
        encode_pos(0, 0, [(1, "A", (0.0, 0.0, 0.0))])  # position without V
    with pytest.raises(ValueError):
        encode_pos(0, 0, [(1, "X", None)])
    with pytest.raises(ValueError):
        encode_pos(0, 0, [(1, "V", (float("nan"), 0.0, 0.0))])
    with pytest.raises(ValueError):  # 16 PTs at 50 m do not fit in 512 bytes
        encode_pos(0, 0, [(i, "V", (50.0, -50.0, 50.0)) for i in range(1, 17)])
    with pytest.raises(ValueError):
        encode_info("LBT,1", "s", "f", 2, 22000)
    with pytest.raises(ValueError):
        encode_err(1, "star * in text")
    with pytest.raises(ValueError):
        build_sentence("LBpos", [])


def test_negative_zero_is_written_as_zero():
    sentence = encode_pos(0, 0, [(1, "V", (-0.0, -1e-9, 1e-9))])
    assert b",1,V,0.00,0.00,0.00*" in sentence


# ---------------------------------------------------------------- strategies

TEXT_ALPHABET = st.characters(min_codepoint=0x20, max_codepoint=0x7E, exclude_characters="$*,")
coordinate_m = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)


@st.composite
def cycles(draw):
    """(seq, t_us, fixes) for any valid LBPOS, shrunk to fit in 512 bytes."""
    seq = draw(st.integers(0, U32_MAX))
    t_us = draw(st.integers(0, U32_MAX))
    n = draw(st.integers(0, 16))
    ids = sorted(draw(st.sets(st.integers(1, 64), min_size=n, max_size=n)))
    fixes = []
    for pt_id in ids:
        status = draw(st.sampled_from("VABN"))
        pos = tuple(draw(coordinate_m) for _ in range(3)) if status == "V" else None
        fixes.append((pt_id, status, pos))
    # Sixteen PTs metres away do not fit in 512 bytes (see sentences.encode_pos);
    # coordinates under 1 m always do: scale down until the sentence fits.
    while len(_pos_bytes(seq, t_us, fixes)) > MAX_SENTENCE_BYTES:
        fixes = [(i, s, None if p is None else tuple(c / 10 for c in p)) for i, s, p in fixes]
    return seq, t_us, fixes


def _pos_bytes(seq, t_us, fixes):
    parts = [f"LBPOS,{seq},{t_us},{len(fixes)}"]
    for pt_id, status, pos in fixes:
        coords = ",,," if pos is None else "," + ",".join(f"{c * 1000:.2f}" for c in pos)
        parts.append(f"{pt_id},{status}{coords}")
    return ("$" + ",".join(parts) + "*XXXX\r\n").encode()


text = st.text(TEXT_ALPHABET, max_size=12)
sentences = st.one_of(
    cycles().map(lambda c: encode_pos(*c)),
    cycles().map(lambda c: encode_pos(*c)),
    cycles().map(lambda c: encode_pos(*c)),
    st.builds(encode_info, text, text, text, st.integers(0, 9), st.integers(1, 10**6)),
    st.sampled_from(["START", "STOP", "CLOCK", "INFO"]).map(encode_ack),
    st.builds(encode_nak, st.sampled_from(["", "INFO", "FOO"]), st.integers(1, 3)),
    st.builds(
        encode_err,
        st.integers(1, 3),
        st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E, exclude_characters="$*")),
    ),
)


# ---------------------------------------------------------------- round trips


def _assert_cycle_matches(cycle, seq, t_us, fixes):
    assert isinstance(cycle, LaserCycle)
    assert (cycle.seq, cycle.t_us) == (seq, t_us)
    assert len(cycle.fixes) == len(fixes)
    for got, (pt_id, status, pos) in zip(cycle.fixes, fixes, strict=True):
        assert (got.pt_id, got.status) == (pt_id, status)
        if pos is None:
            assert got.pos_m is None
        else:
            for g, want in zip(got.pos_m, pos, strict=True):
                assert abs(g - want) <= QUANTUM_M + 1e-12


@FAST
@given(cycles())
def test_lbpos_round_trip_within_quantisation(cycle):
    seq, t_us, fixes = cycle
    wire = encode_pos(seq, t_us, fixes)
    assert len(wire) <= MAX_SENTENCE_BYTES
    [decoded], decoder = decode_all(wire)
    _assert_cycle_matches(decoded, seq, t_us, fixes)
    assert decoded.t_device_us == t_us
    # the decoded record encodes to the same bytes (two decimals are a fixed point)
    assert encode_pos(decoded.seq, decoded.t_us, decoded.fixes) == wire
    assert decoder.counters.records == 1


@FAST
@given(text, text, text, st.integers(0, U32_MAX), st.integers(1, U32_MAX))
def test_lbinf_round_trip(model, serial, firmware, beacons, period_us):
    [info], _ = decode_all(encode_info(model, serial, firmware, beacons, period_us))
    assert info == LaserInfo(model, serial, firmware, beacons, period_us, 0)


@FAST
@given(text.filter(bool), text, st.integers(0, U32_MAX))
def test_ack_nak_round_trip(verb, nak_verb, code):
    ack, nak = encode_ack(verb), encode_nak(nak_verb, code)
    events, _ = decode_all(ack + nak)
    assert events == [LaserAck(verb, -len(nak) * BYTE_NS), LaserNak(nak_verb, code, 0)]


# ---------------------------------------------------------------- corruption


@st.composite
def damage(draw, sentence: bytes) -> bytes:
    """`sentence` changed in one of the ways a serial line changes bytes."""
    kind = draw(st.sampled_from(["flip", "truncate", "drop", "insert", "replace", "burst"]))
    i = draw(st.integers(0, len(sentence) - 1))
    if kind == "flip":
        bit = draw(st.integers(0, 7))
        return sentence[:i] + bytes([sentence[i] ^ (1 << bit)]) + sentence[i + 1 :]
    if kind == "truncate":
        return sentence[:i]
    if kind == "drop":
        k = draw(st.integers(1, 4))
        return sentence[:i] + sentence[i + k :]
    if kind == "insert":  # inside: before the `$` or after the `\r` it may stay intact
        i = min(max(i, 1), len(sentence) - 2)
        return sentence[:i] + draw(st.binary(min_size=1, max_size=4)) + sentence[i:]
    if kind == "replace":
        return sentence[:i] + bytes([sentence[i] ^ draw(st.integers(1, 255))]) + sentence[i + 1 :]
    # burst: up to 16 consecutive bits flipped (CRC-16 always detects these)
    mask = draw(st.integers(1, 0xFFFF))
    j = min(i, len(sentence) - 2)
    flipped = (int.from_bytes(sentence[j : j + 2], "big") ^ mask).to_bytes(2, "big")
    return sentence[:j] + flipped + sentence[j + 2 :]


garbage = st.lists(
    st.one_of(
        st.binary(max_size=12),
        st.sampled_from([b"$", b"\n", b"\r\n", b"*", b",", b"$LBPOS,1,2,", b"*FFFF\r\n", b"\x00"]),
    ),
    max_size=6,
).map(b"".join)


@st.composite
def damaged_streams(draw):
    """(stream, intact) where intact lists (sentence, index of its `\\n`) in order."""
    stream = bytearray()
    intact: list[tuple[bytes, int]] = []
    damaged = 0
    for sentence in draw(st.lists(sentences, min_size=1, max_size=10)):
        stream += draw(garbage)
        if draw(st.integers(0, 2)) == 0:
            bad = draw(damage(sentence))
            stream += bad
            damaged += bool(bad)  # truncated to nothing: no bytes to discard
        else:
            stream += sentence
            intact.append((sentence, len(stream) - 1))
    # End with a clean sentence, so that nothing is left half-read.
    stream += draw(garbage)
    stream += encode_ack("STOP")
    intact.append((encode_ack("STOP"), len(stream) - 1))
    return bytes(stream), intact, damaged


def _no_accidental_sentences(stream: bytes, intact_ends: set[int]) -> bool:
    """True when no frame in `stream` but the intact ones is a valid sentence.

    A reference cut independent of the scanner: every `$` starts a candidate
    running to the first `\\n`, unless another `$` comes first; at most 512
    bytes. A candidate is valid when its CRC is right and it decodes alone.
    """
    for m in re.finditer(rb"\$[^$\n]*\n", stream):
        if m.end() - m.start() > MAX_SENTENCE_BYTES or m.end() - 1 in intact_ends:
            continue
        if isinstance(unframe(m.group()), bytes) and decode_all(m.group())[0]:
            return False
    return True


def _chunks(stream: bytes, cuts: list[int]) -> list[tuple[bytes, int]]:
    """Cut `stream` at `cuts`; stamp each chunk with its last byte's arrival."""
    bounds = sorted({0, len(stream), *(c % (len(stream) + 1) for c in cuts)})
    return [(stream[a:b], T0_NS + b * BYTE_NS) for a, b in itertools.pairwise(bounds)]


def _expected(intact):
    """What a clean decoder makes of the intact sentences, with their own arrival times."""
    events, _ = decode_all(b"".join(s for s, _ in intact))
    assert len(events) == len(intact)  # every generated sentence is valid
    return [
        dataclasses.replace(e, t_rx_ns=T0_NS + (end + 1) * BYTE_NS)
        for e, (_, end) in zip(events, intact, strict=True)
    ]


@FAST
@given(damaged_streams(), st.lists(st.integers(0, 10**6), max_size=30))
def test_damaged_stream_yields_exactly_the_intact_sentences(case, cuts):
    stream, intact, damaged = case
    assume(_no_accidental_sentences(stream, {end for _, end in intact}))
    decoder = LaserDecoder(byte_ns=BYTE_NS)
    events = []
    for chunk, t_rx_ns in _chunks(stream, cuts):
        decoder.receive_data(chunk, t_rx_ns)
        events += decoder.drain()

    expected = _expected(intact)
    assert events == expected

    counters = decoder.counters
    assert counters.bytes == len(stream)
    assert counters.records == sum(isinstance(e, LaserCycle) for e in expected)
    assert counters.replies == len(expected) - counters.records
    assert counters.device_errors == sum(isinstance(e, LaserError) for e in expected)
    assert counters.lost_cycles == sum(e.lost_cycles for e in expected if isinstance(e, LaserCycle))
    used = sum(len(s) for s, _ in intact)
    assert used + counters.discarded_bytes + decoder.buffered_bytes == len(stream)
    assert decoder.buffered_bytes == 0
    if damaged:
        assert counters.discarded_bytes > 0


@FAST
@given(st.lists(sentences, min_size=1, max_size=12), st.lists(st.integers(0, 10**6), max_size=40))
def test_chunking_does_not_change_events_and_back_dates_t_rx(sentence_list, cuts):
    stream = b"".join(sentence_list)
    ends, pos = [], 0
    for s in sentence_list:
        pos += len(s)
        ends.append(pos - 1)
    decoder = LaserDecoder(byte_ns=BYTE_NS)
    events = []
    for chunk, t_rx_ns in _chunks(stream, cuts):
        decoder.receive_data(chunk, t_rx_ns)
        events += decoder.drain()
    assert events == _expected(list(zip(sentence_list, ends, strict=True)))
    assert decoder.counters.discarded_bytes == 0
    assert decoder.counters.crc_errors == decoder.counters.malformed == 0


@FAST
@given(st.lists(st.binary(max_size=80), max_size=20), st.lists(sentences, max_size=3))
def test_arbitrary_bytes_never_raise(noise, valid):
    decoder = LaserDecoder()
    fed = 0
    for i, chunk in enumerate(noise):
        decoder.receive_data(chunk, i)
        fed += len(chunk)
        if i < len(valid):  # a valid sentence right after noise still decodes
            decoder.drain()
            decoder.receive_data(valid[i], i)
            fed += len(valid[i])
            assert decoder.drain()
    assert decoder.counters.bytes == fed


def test_byte_by_byte_feeding_equals_one_chunk():
    wire = EXAMPLE_POS * 3 + encode_ack("START") + b"noise$LB" + EXAMPLE_POS
    one, _ = decode_all(wire, t_rx_ns=T0_NS + len(wire) * BYTE_NS)
    decoder = LaserDecoder(byte_ns=BYTE_NS)
    many = []
    for i in range(len(wire)):
        decoder.receive_data(wire[i : i + 1], T0_NS + (i + 1) * BYTE_NS)
        many += decoder.drain()
    assert many == one
    assert len(many) == 5

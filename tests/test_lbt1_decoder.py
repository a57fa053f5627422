"""LBT-1 host decoder: seq gaps, t_us unwrap, time stamps, framing and strict fields."""

from __future__ import annotations

import pytest

from hybridd.protocols.lbt1 import LaserDecoder, encode_ack, encode_err, encode_pos
from hybridd.protocols.lbt1.crc import crc16
from hybridd.records import LaserAck, LaserCycle, LaserError

BYTE_NS = 86806
WRAP = 2**32
GOOD = encode_pos(7, 1000, [(1, "V", (1.0, 2.0, 3.0)), (2, "N", None)])


def frame(body: bytes) -> bytes:
    """A frame with a correct CRC around any body (to test field parsing alone)."""
    return b"$" + body + b"*%04X\r\n" % crc16(body)


def cycles_of(decoder: LaserDecoder) -> list[LaserCycle]:
    return [e for e in decoder.drain() if isinstance(e, LaserCycle)]


def feed_cycles(decoder: LaserDecoder, pairs) -> list[LaserCycle]:
    for seq, t_us in pairs:
        decoder.receive_data(encode_pos(seq, t_us, []), 0)
    return cycles_of(decoder)


# ---------------------------------------------------------------- seq


def test_seq_gap_counts_lost_cycles():
    decoder = LaserDecoder()
    got = feed_cycles(decoder, [(10, 0), (11, 1), (14, 2), (15, 3), (25, 4)])
    assert [c.lost_cycles for c in got] == [0, 0, 2, 0, 9]
    assert decoder.counters.lost_cycles == 11
    assert decoder.counters.records == 5


def test_seq_wrap_is_not_a_gap():
    decoder = LaserDecoder()
    got = feed_cycles(decoder, [(WRAP - 2, 0), (WRAP - 1, 1), (0, 2), (2, 3)])
    assert [c.lost_cycles for c in got] == [0, 0, 0, 1]
    assert decoder.counters.lost_cycles == 1


def test_seq_gap_across_the_wrap():
    decoder = LaserDecoder()
    got = feed_cycles(decoder, [(WRAP - 3, 0), (1, 1)])
    assert [c.lost_cycles for c in got] == [0, 3]


def test_seq_going_back_or_repeating_is_a_restart_not_billions_lost():
    decoder = LaserDecoder()
    got = feed_cycles(decoder, [(100, 0), (100, 1), (50, 2), (51, 3), (53, 4)])
    assert [c.lost_cycles for c in got] == [0, 0, 0, 0, 1]
    assert decoder.counters.lost_cycles == 1


def test_ack_start_and_stop_restart_seq_counting():
    decoder = LaserDecoder()
    decoder.receive_data(encode_pos(10, 0, []) + encode_ack("STOP") + encode_ack("START"), 0)
    decoder.receive_data(encode_pos(500, 1, []), 0)
    assert [c.lost_cycles for c in cycles_of(decoder)] == [0, 0]
    assert decoder.counters.lost_cycles == 0


# ---------------------------------------------------------------- t_us


def test_t_us_unwraps_on_wrap():
    decoder = LaserDecoder()
    t = [WRAP - 30000, WRAP - 8000, 14000, 36000]
    got = feed_cycles(decoder, enumerate(t))
    assert [c.t_us for c in got] == t
    assert [c.t_device_us for c in got] == [WRAP - 30000, WRAP - 8000, WRAP + 14000, WRAP + 36000]


def test_t_us_unwraps_twice_and_after_a_long_gap():
    decoder = LaserDecoder()
    t = [10, 3_000_000_000, 5, 4_000_000_000, 7]  # forward jumps of any size are forward
    got = feed_cycles(decoder, enumerate(t))
    assert [c.t_device_us for c in got] == [
        10,
        3_000_000_000,
        WRAP + 5,
        WRAP + 4_000_000_000,
        2 * WRAP + 7,
    ]


def test_backwards_step_of_exactly_half_the_range_is_not_a_wrap():
    decoder = LaserDecoder()
    got = feed_cycles(decoder, [(0, 2**31 + 100), (1, 100), (2, 2**31 + 101), (3, 99)])
    # 2**31 + 100 → 100 is a step of exactly 2**31: a clock reset, not a wrap;
    # 2**31 + 101 → 99 is a step of 2**31 + 2: a wrap.
    assert [c.t_device_us for c in got] == [2**31 + 100, 100, 2**31 + 101, WRAP + 99]


def test_small_backwards_step_is_a_missed_clock_reset():
    decoder = LaserDecoder()
    got = feed_cycles(decoder, [(0, WRAP - 10), (1, 20), (2, 900_000), (3, 22000), (4, 44000)])
    # wrap (base 2**32), then 900_000 → 22000 steps back by < 2**31: restart at t_us
    assert [c.t_device_us for c in got] == [WRAP - 10, WRAP + 20, WRAP + 900_000, 22000, 44000]


def test_ack_clock_restarts_the_unwrap():
    decoder = LaserDecoder()
    decoder.receive_data(encode_pos(0, WRAP - 10, []) + encode_pos(1, 20, []), 0)
    decoder.receive_data(encode_ack("CLOCK") + encode_pos(2, 22000, []), 0)
    events = decoder.drain()
    assert isinstance(events[2], LaserAck)
    assert [e.t_device_us for e in events if isinstance(e, LaserCycle)] == [
        WRAP - 10,
        WRAP + 20,
        22000,
    ]


def test_reset_clock_restarts_the_unwrap():
    decoder = LaserDecoder()
    feed_cycles(decoder, [(0, WRAP - 10), (1, 20)])
    decoder.reset_clock()
    [cycle] = feed_cycles(decoder, [(2, 3_000_000_000)])  # would be a forward jump from 20
    assert cycle.t_device_us == 3_000_000_000


def test_reset_forgets_stream_state_and_partial_sentence():
    decoder = LaserDecoder()
    decoder.receive_data(encode_pos(5, WRAP - 10, []) + GOOD[:30], 0)
    decoder.reset()
    assert decoder.drain() == []
    assert decoder.buffered_bytes == 0
    decoder.receive_data(GOOD[30:] + encode_pos(9, 1, []), 0)
    [cycle] = cycles_of(decoder)
    assert (cycle.seq, cycle.lost_cycles, cycle.t_device_us) == (9, 0, 1)
    assert decoder.counters.discarded_bytes == len(GOOD)  # the 30 flushed, the rest noise


# ---------------------------------------------------------------- time stamps


def test_t_rx_is_back_dated_by_the_bytes_after_the_sentence():
    decoder = LaserDecoder(byte_ns=BYTE_NS)
    second = encode_ack("START")
    tail = b"$LBPOS,8"  # the start of the next sentence
    decoder.receive_data(GOOD + second + tail, 1_000_000_000)
    first_ev, second_ev = decoder.drain()
    assert first_ev.t_rx_ns == 1_000_000_000 - (len(second) + len(tail)) * BYTE_NS
    assert second_ev.t_rx_ns == 1_000_000_000 - len(tail) * BYTE_NS


def test_t_rx_of_a_straddling_sentence_comes_from_the_chunk_of_its_last_byte():
    decoder = LaserDecoder(byte_ns=100)
    decoder.receive_data(GOOD[:-1], 5_000)
    assert decoder.drain() == []
    decoder.receive_data(GOOD[-1:] + b"xyz", 9_000)
    [cycle] = decoder.drain()
    assert cycle.t_rx_ns == 9_000 - 3 * 100


def test_default_byte_time_is_115200_baud_8n1():
    assert LaserDecoder().byte_ns == 86806  # 10 bits / 115200 Bd


# ---------------------------------------------------------------- framing


def test_noise_between_sentences_is_discarded_and_counted():
    decoder = LaserDecoder()
    decoder.receive_data(b"\x00\xffgarbage" + GOOD + b"\r\n\n" + GOOD, 0)
    assert len(cycles_of(decoder)) == 2
    c = decoder.counters
    assert c.discarded_bytes == 9 + 3
    assert c.resyncs == 2
    assert c.malformed == c.crc_errors == 0


def test_bad_crc_is_discarded_whole_and_counted():
    bad = GOOD.replace(b"1000.00", b"1000.01")
    decoder = LaserDecoder()
    decoder.receive_data(bad + GOOD, 0)
    assert len(cycles_of(decoder)) == 1
    assert decoder.counters.crc_errors == 1
    assert decoder.counters.discarded_bytes == len(bad)


def test_dollar_inside_a_partial_sentence_restarts_there():
    decoder = LaserDecoder()
    decoder.receive_data(GOOD[:40], 0)
    decoder.receive_data(GOOD, 0)
    assert len(cycles_of(decoder)) == 1
    assert decoder.counters.malformed == 1
    assert decoder.counters.discarded_bytes == 40


def test_overlong_sentence_is_dropped_and_the_next_one_decodes():
    body = b"LBPOS,1,2,16" + b"".join(
        b",%d,V,50000.00,-50000.00,50000.00" % i for i in range(1, 17)
    )
    overlong = frame(body)
    assert len(overlong) > 512
    decoder = LaserDecoder()
    decoder.receive_data(overlong[:300], 0)
    decoder.receive_data(overlong[300:] + GOOD, 0)
    assert [c.seq for c in cycles_of(decoder)] == [7]
    assert decoder.counters.malformed == 1
    assert decoder.counters.discarded_bytes == len(overlong)


def test_sentence_of_exactly_512_bytes_is_accepted():
    text = b"x" * (512 - len(b"$LBERR,1,*XXXX\r\n"))
    sentence = frame(b"LBERR,1," + text)
    assert len(sentence) == 512
    decoder = LaserDecoder()
    decoder.receive_data(sentence, 0)
    assert decoder.drain() == [LaserError(1, text.decode(), 0)]
    assert decoder.counters.device_errors == 1
    decoder.receive_data(frame(b"LBERR,1,x" + text), 0)
    assert decoder.drain() == []
    assert decoder.counters.malformed == 1


@pytest.mark.parametrize(
    "wire",
    [
        GOOD[:-2] + b"\n",  # no \r
        GOOD.replace(b"*", b"#"),  # no *
        b"$LBACK,START*f1ef\r\n",  # lower-case hex
        b"$LBACK,START*F1E\r\n",  # three hex digits
        b"$LBACK,START*F1EF \r\n",  # a space before the terminator
        b"$*\r\n",  # too short
    ],
)
def test_broken_framing_is_malformed(wire):
    decoder = LaserDecoder()
    decoder.receive_data(wire, 0)
    assert decoder.drain() == []
    assert decoder.counters.malformed == 1
    assert decoder.counters.discarded_bytes == len(wire)


# ---------------------------------------------------------------- strict fields

BAD_BODIES = [
    b"LBPOS,1,2,1",  # n = 1 but no group
    b"LBPOS,1,2,0,1,N,,,",  # n = 0 but one group
    b"LBPOS,1,2,2,1,N,,,",  # n = 2 but one group
    b"LBPOS,1,2,1,0,N,,,",  # id 0
    b"LBPOS,1,2,1,65,N,,,",  # id 65
    b"LBPOS,1,2,2,3,N,,,,2,N,,,",  # ids descending
    b"LBPOS,1,2,2,3,N,,,,3,N,,,",  # id repeated
    b"LBPOS,1,2,1,1,X,,,",  # unknown status
    b"LBPOS,1,2,1,1,V,,,",  # V without position
    b"LBPOS,1,2,1,1,V,1.00,2.00",  # V with two coordinates
    b"LBPOS,1,2,1,1,A,1.00,2.00,3.00",  # A with a position
    b"LBPOS,1,2,1,1,V,1.0,2.00,3.00",  # one decimal
    b"LBPOS,1,2,1,1,V,1.000,2.00,3.00",  # three decimals
    b"LBPOS,1,2,1,1,V,1,2.00,3.00",  # no decimals
    b"LBPOS,1,2,1,1,V,+1.00,2.00,3.00",  # plus sign
    b"LBPOS,1,2,1,1,V,.50,2.00,3.00",  # no integer digit
    b"LBPOS,1,2,1,1,V,1e3,2.00,3.00",  # exponent
    b"LBPOS,1,2,1,1,V,nan,2.00,3.00",
    b"LBPOS,4294967296,2,0",  # seq out of range
    b"LBPOS,1,4294967296,0",  # t_us out of range
    b"LBPOS,-1,2,0",
    b"LBPOS,1, 2,0",  # space
    b"LBPOS,,2,0",  # empty seq
    b"LBPOS,1,2,17" + b"".join(b",%d,N,,," % i for i in range(1, 18)),  # 17 groups
    b"LBPOS,1,2,0,",  # trailing comma
    b"LBPOS,1,2",  # missing n
    b"LBINF,LBT-1,SN,1.0,2",  # four fields
    b"LBINF,LBT-1,SN,1.0,2,22000,x",  # six fields
    b"LBINF,LBT-1,SN,1.0,two,22000",
    b"LBINF,LBT-1,SN,1.0,2,0",  # period 0
    b"LBINF,LBT\x01,SN,1.0,2,22000",  # control character
    b"LBACK",
    b"LBACK,",  # empty verb
    b"LBACK,START,1",
    b"LBNAK,START",  # no code
    b"LBNAK,START,x",
    b"LBERR,,text",
    b"LBERR,1",
    b"LBERR,1,caf\xc3\xa9",  # not ASCII
    b"LBCMD,INFO",  # a host command: not for the host
    b"LBXYZ,1",  # unknown type
    b"lbpos,1,2,0",  # lower-case type
    b"LBPOSX,1,2,0",
    b"",
]


@pytest.mark.parametrize("body", BAD_BODIES)
def test_a_field_that_does_not_parse_discards_the_sentence(body):
    decoder = LaserDecoder()
    sentence = frame(body)
    decoder.receive_data(sentence + GOOD, 0)
    events = decoder.drain()
    assert len(events) == 1 and events[0].seq == 7  # only the good one
    assert decoder.counters.malformed == 1
    assert decoder.counters.crc_errors == 0
    assert decoder.counters.discarded_bytes == len(sentence)


@pytest.mark.parametrize(
    ("body", "check"),
    [
        (b"LBPOS,007,0002,01,01,V,-0.00,0.00,00012.30", "leading zeros"),
        (b"LBPOS,4294967295,4294967295,0", "maxima"),
        (b"LBERR,2,beacon B, sync lost", "comma in error text"),
        (b"LBNAK,,1", "empty NAK verb"),
        (b"LBINF,,,,0,1", "empty identity fields"),
    ],
)
def test_accepted_edge_cases(body, check):
    decoder = LaserDecoder()
    decoder.receive_data(frame(body), 0)
    [event] = decoder.drain()
    if check == "leading zeros":
        assert (event.seq, event.t_us) == (7, 2)
        assert event.fixes[0].pos_m == (-0.0, 0.0, 0.0123)
    elif check == "maxima":
        assert (event.seq, event.t_us) == (WRAP - 1, WRAP - 1)
    elif check == "comma in error text":
        assert event == LaserError(2, "beacon B, sync lost", 0)
    assert decoder.counters.malformed == 0


def test_error_sentence_counts_device_errors():
    decoder = LaserDecoder()
    decoder.receive_data(encode_err(1, "beacon A sync lost") + encode_err(3, "overrun"), 0)
    assert [e.code for e in decoder.drain()] == [1, 3]
    assert decoder.counters.device_errors == 2
    assert decoder.counters.replies == 2

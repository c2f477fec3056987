"""The sans-I/O Colossus parser and encoder: golden bytes, round trips, every drop reason, and
a property test over generated streams of valid frames interleaved with garbage."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from k2pi.link.colossus import (
    SIGNATURE,
    ColossusParser,
    Configuration,
    ConfigurationRequest,
    FftData,
    Health,
    KeepAlive,
    RevolutionAssembler,
    StartFftData,
    StopFftData,
    encode,
    frame,
    parse_all,
)

SIG_HEX = "00 01 03 03 07 07 0F 0F 1F 1F 3F 3F 7F 7F FE FE"


def hx(s: str) -> bytes:
    return bytes.fromhex(s.replace("|", " "))


# Golden frames, derived by hand from the tables in shared/spec/navtech-colossus.md.
GOLDEN = [
    (KeepAlive(), SIG_HEX + " 01 01 00 00 00 00"),
    (ConfigurationRequest(), SIG_HEX + " 01 14 00 00 00 00"),
    (StartFftData(), SIG_HEX + " 01 15 00 00 00 00"),
    (StopFftData(), SIG_HEX + " 01 16 00 00 00 00"),
    (Health(b"\x08\x01"), SIG_HEX + " 01 28 00 00 00 02 | 08 01"),
    (
        # 400 az, bin 1752 (0.1752 m), 3768 bins, 5600 counts, 4000 mHz, 1600 msg/s, 1.0, 0.5 m
        Configuration(400, 1752, 3768, 5600, 4000, 1600, 1.0, 0.5),
        SIG_HEX + " 01 0A 00 00 00 14 | 01 90 | 06 D8 | 0E B8 | 15 E0 | 0F A0 | 06 40"
        " | 3F 80 00 00 | 3F 00 00 00",
    ),
    (
        Configuration(360, 10000, 97, 5760, 1000, 360, 0.5, 3.0, protobuf=b"\x0a\x00"),
        SIG_HEX + " 01 0A 00 00 00 16 | 01 68 | 27 10 | 00 61 | 16 80 | 03 E8 | 01 68"
        " | 3F 00 00 00 | 40 40 00 00 | 0A 00",
    ),
    (
        # ntp fields little-endian: 0x65A1B2C3 -> C3 B2 A1 65, 123456789 = 0x075BCD15
        FftData(0x1234, 0x0ABC, 0x65A1B2C3, 123456789, b"\x01\x02\x03", 8),
        SIG_HEX + " 01 1E 00 00 00 11 | 00 0E | 12 34 | 0A BC | C3 B2 A1 65 | 15 CD 5B 07"
        " | 01 02 03",
    ),
    (
        # 16-bit bins little-endian: 0x0102, 0xFFFE
        FftData(65535, 5599, 1, 2, b"\x02\x01\xfe\xff", 16),
        SIG_HEX + " 01 1F 00 00 00 12 | 00 0E | FF FF | 15 DF | 01 00 00 00 | 02 00 00 00"
        " | 02 01 FE FF",
    ),
]


@pytest.mark.parametrize("message,golden", GOLDEN, ids=[type(m).__name__ for m, _ in GOLDEN])
def test_golden_bytes(message, golden):
    assert encode(message) == hx(golden)
    msgs, stats = parse_all(hx(golden))
    assert msgs == [message]
    assert stats.dropped == 0 and stats.garbage_bytes == 0


def test_fft_bins_views_follow_endianness():
    m16 = parse_all(hx(GOLDEN[-1][1]))[0][0]
    assert m16.bins_array.tolist() == [0x0102, 0xFFFE]
    m8 = parse_all(hx(GOLDEN[-2][1]))[0][0]
    assert m8.bins_array.dtype == np.uint8 and m8.bins_array.tolist() == [1, 2, 3]


def test_configuration_range_axis():
    c = Configuration(360, 2500, 4, 5760, 1000, 360, 1.0, 3.0)
    np.testing.assert_allclose(c.range_axis_m(), [3.0, 3.25, 3.5, 3.75])
    assert c.rotation_rate_hz == 1.0


# ----------------------------------------------------------------------------- strategies

u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def fft8():
    return st.builds(FftData, u16, u16, u32, u32, st.binary(min_size=0, max_size=64), st.just(8))


def fft16():
    return st.builds(FftData, u16, u16, u32, u32,
                     st.lists(u16, max_size=32).map(lambda v: np.array(v, "<u2").tobytes()),
                     st.just(16))


def configuration():
    return st.builds(Configuration, u16, u16, u16, u16, u16, u16, f32, f32,
                     protobuf=st.binary(max_size=16))


def valid_messages(fft):
    return st.one_of(
        st.just(KeepAlive()), st.just(ConfigurationRequest()), st.just(StartFftData()),
        st.just(StopFftData()), st.builds(Health, st.binary(max_size=32)), configuration(),
        fft,
    )


@given(valid_messages(st.one_of(fft8(), fft16())))
@settings(max_examples=500)
def test_round_trip_every_message_type(message):
    data = encode(message)
    msgs, stats = parse_all(data)
    assert msgs == [message]
    assert stats.messages == 1 and stats.dropped == 0


def no_signature(b: bytes) -> bool:
    return SIGNATURE not in b


# Garbage items: (bytes, number of valid-looking frames it may corrupt into an extra delivery)
def garbage():
    random_bytes = st.binary(min_size=1, max_size=80).filter(no_signature).map(lambda b: (b, 0))
    sig_prefix = st.integers(1, 15).map(lambda k: (SIGNATURE[:k], 0))
    bad_version = st.tuples(st.integers(0, 255).filter(lambda v: v != 1),
                            st.binary(max_size=20).filter(no_signature)).map(
        lambda t: (frame(1, t[1], version=t[0]), 0))
    bad_length = st.tuples(st.integers(1_000_000, 0xFFFFFFFF), st.binary(max_size=10)).map(
        lambda t: (SIGNATURE + struct.pack(">BBI", 1, 30, t[0]) + t[1], 0))
    unknown = st.tuples(st.integers(0, 255).filter(lambda i: i not in (1, 10, 20, 21, 22, 30, 31,
                                                                         40)),
                        st.binary(max_size=20)).map(lambda t: (frame(t[0], t[1]), 0))
    wrong_depth = fft16().map(lambda m: (encode(m), 0))
    malformed = st.one_of(
        st.binary(max_size=13).map(lambda b: (frame(30, b), 0)),
        st.binary(max_size=19).map(lambda b: (frame(10, b), 0)),
    )
    truncated = st.tuples(valid_messages(fft8()), st.floats(0.0, 1.0)).map(_truncate)
    return st.one_of(random_bytes, sig_prefix, bad_version, bad_length, unknown, wrong_depth,
                     malformed, truncated)


def _truncate(t):
    msg, frac = t
    data = encode(msg)
    cut = 1 + int(frac * (len(data) - 2))  # keep 1 .. len-1 bytes
    # A truncated frame followed by garbage that happens to fill its declared length is
    # indistinguishable from a valid frame: it may come out (corrupt) as one extra message.
    return data[:cut], 1 if cut >= 16 else 0


@given(
    items=st.lists(st.one_of(valid_messages(fft8()).map(lambda m: ("ok", m)),
                             garbage().map(lambda g: ("bad", g))), max_size=24),
    cuts=st.lists(st.integers(0, 10_000), max_size=20),
)
@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_property_interleaved_garbage_recovers_every_valid_message(items, cuts):
    stream = bytearray()
    expected = []
    may_corrupt = 0
    for kind, item in items:
        if kind == "ok":
            stream += encode(item)
            expected.append(item)
        else:
            data, extra = item
            stream += data
            may_corrupt += extra
    # The stream ends with a keep-alive so a trailing garbage frame cannot hold the last one.
    stream += encode(KeepAlive())
    expected.append(KeepAlive())
    data = bytes(stream)
    points = sorted({c % (len(data) + 1) for c in cuts})
    parser = ColossusParser(bit_depth=8)
    got = []
    prev = 0
    for c in [*points, len(data)]:
        parser.feed(data[prev:c])
        got.extend(parser.messages())
        prev = c
    # Every valid message comes out, in order (subsequence); any extra is an overlapped frame.
    it = iter(got)
    assert all(any(g == e for g in it) for e in expected), (expected, got)
    assert len(got) - len(expected) <= may_corrupt
    # Deterministic regardless of where the stream was split.
    whole, _ = parse_all(data, bit_depth=8)
    assert whole == got


# ----------------------------------------------------------------------------- each reason


def one(**kw):
    return ColossusParser(**kw)


def test_random_bytes_are_counted_and_skipped():
    rng = np.random.default_rng(1)
    junk = rng.integers(0, 256, 5000, dtype=np.uint8).tobytes()
    assert SIGNATURE not in junk
    msgs, st_ = parse_all(junk + encode(KeepAlive()))
    assert msgs == [KeepAlive()]
    assert st_.garbage_bytes == 5000 and st_.resyncs == 1


def test_wrong_signature():
    bad = bytearray(encode(KeepAlive()))
    bad[7] ^= 0xFF
    msgs, st_ = parse_all(bytes(bad) + encode(StopFftData()))
    assert msgs == [StopFftData()] and st_.garbage_bytes == 22


def test_wrong_version():
    msgs, st_ = parse_all(frame(1, version=2) + encode(KeepAlive()))
    assert msgs == [KeepAlive()] and st_.bad_version == 1


@pytest.mark.parametrize("length,negative", [(1_000_000, 0), (0x7FFFFFFF, 0), (0xFFFFFFFF, 1),
                                             (0x80000000, 1)])
def test_oversized_or_negative_length(length, negative):
    head = SIGNATURE + struct.pack(">BBI", 1, 30, length)
    msgs, st_ = parse_all(head + b"\x00" * 30 + encode(KeepAlive()))
    assert msgs == [KeepAlive()]
    assert st_.bad_length == 1 and st_.negative_length == negative


def test_truncated_frame_does_not_swallow_the_next():
    f = encode(FftData(1, 2, 3, 4, bytes(100)))
    p = one()
    p.feed(f[:60])
    assert p.messages() == []
    p.feed(encode(KeepAlive()))  # seen at once, not after 100 more bytes
    assert p.messages() == [KeepAlive()] and p.stats.truncated == 1


def test_frame_short_by_a_few_bytes_is_counted_overlapped_and_next_recovered():
    f = encode(FftData(1, 2, 3, 4, bytes(100)))
    msgs, st_ = parse_all(f[:-5] + encode(StopFftData()) + encode(KeepAlive()))
    assert msgs[-2:] == [StopFftData(), KeepAlive()]
    assert st_.overlapped == 1


def test_unknown_id_ignored_but_counted():
    msgs, st_ = parse_all(frame(120, b"nav") + frame(41) + encode(KeepAlive()))
    assert msgs == [KeepAlive()] and st_.unknown_id == 2 and st_.dropped == 0


def test_16_bit_when_8_bit_configured():
    m16 = FftData(1, 2, 3, 4, bytes(8), 16)
    m8 = FftData(2, 3, 3, 4, bytes(8), 8)
    msgs, st_ = parse_all(encode(m16) + encode(m8), bit_depth=8)
    assert msgs == [m8] and st_.wrong_bit_depth == 1
    msgs, st_ = parse_all(encode(m16) + encode(m8), bit_depth=16)
    assert msgs == [m16] and st_.wrong_bit_depth == 1


def test_malformed_payloads():
    odd16 = frame(31, struct.pack(">HHH", 14, 0, 0) + bytes(8) + b"\x01")
    bad_offset = frame(30, struct.pack(">HHH", 99, 0, 0) + bytes(8))
    msgs, st_ = parse_all(frame(10, bytes(19)) + frame(30, bytes(13)) + odd16 + bad_offset
                          + encode(KeepAlive()))
    assert msgs == [KeepAlive()] and st_.malformed == 4


def test_configuration_change_mid_stream_is_counted_and_delivered():
    a = Configuration(360, 10000, 4, 5760, 1000, 360, 1.0, 3.0)
    b = Configuration(360, 10000, 8, 5760, 1000, 360, 1.0, 3.0)
    p = one()
    p.feed(encode(a) + encode(a) + encode(b))
    assert p.messages() == [a, a, b]
    assert p.stats.configuration_changes == 1 and p.configuration == b


def test_parser_never_raises_on_random_input():
    rng = np.random.default_rng(7)
    p = one()
    for _ in range(200):
        n = int(rng.integers(0, 3000))
        chunk = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        if rng.random() < 0.3:
            chunk += SIGNATURE + bytes(rng.integers(0, 256, 6, dtype=np.uint8))
        p.feed(chunk)
        p.messages()
    assert p.buffered < 1_000_000 + 64


# ----------------------------------------------------------------------------- assembler

CFG = Configuration(4, 10000, 3, 8, 1000, 4, 1.0, 3.0)


def az_msg(sweep, az, t=0):
    return FftData(sweep & 0xFFFF, az, 1000 + t, 500_000_000, bytes([az, sweep & 0xFF, 7]))


def test_assembler_completes_at_last_slot_or_wrap_and_counts_lost_packets():
    asm = RevolutionAssembler(CFG)
    out = []
    sweep = 65533  # crosses the 16-bit wrap of the sweep counter
    for rev in range(4):
        for az in (0, 2, 4, 6):
            if (rev, az) in ((1, 4), (2, 6)):
                sweep += 1  # lost on the way
                continue
            r = asm.push(az_msg(sweep, az))
            sweep += 1
            if r is not None:
                out.append(r)
    # rev 0, 1 complete at their last slot; rev 2 lost it, so it completes at the wrap
    assert [len(r) for r in out] == [4, 3, 3, 4] and asm.flush() is None
    assert [r.lost_packets for r in out] == [0, 1, 0, 1] and asm.stats.lost_packets == 2
    assert not any(r.partial for r in out)
    np.testing.assert_allclose(out[1].azimuth_rad, np.array([0, 2, 6]) * 2 * np.pi / 8)
    np.testing.assert_array_equal(out[1].bins[:, 0], [0, 2, 6])
    np.testing.assert_array_equal(out[2].sweep_counter, [(65533 + 8 + i) & 0xFFFF
                                                         for i in range(3)])
    np.testing.assert_allclose(out[0].t_unix_s, 1000.5)


def test_assembler_marks_a_revolution_joined_midway_partial():
    asm = RevolutionAssembler(CFG)
    assert asm.push(az_msg(0, 4)) is None
    r = asm.push(az_msg(1, 6))
    assert r is not None and r.partial and len(r) == 2
    asm.push(az_msg(2, 0))
    tail = asm.flush()
    assert tail is not None and tail.partial and len(tail) == 1


def test_assembler_rejects_wrong_bin_count():
    asm = RevolutionAssembler(CFG)
    asm.push(FftData(0, 0, 0, 0, bytes(5)))
    assert asm.stats.bin_count_mismatch == 1 and asm.flush() is None


def test_assembler_drops_a_bit_depth_switch_inside_a_revolution():
    asm = RevolutionAssembler(CFG)
    asm.push(az_msg(0, 0))
    asm.push(FftData(1, 2, 0, 0, bytes(6), 16))  # 3 bins, 16-bit: same count, other depth
    r = asm.push(az_msg(2, 6))
    assert asm.stats.bin_count_mismatch == 1 and r is not None and len(r) == 2

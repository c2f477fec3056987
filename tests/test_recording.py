"""Recordings: round trip, streaming, truncation, SIGKILL, corruption, and the documented layout.

Every test writes real MCAP files on disk; the mcap library's own readers are the independent
check that the files are valid MCAP, and a recording written by plain ``mcap`` from the layout
in docs/recording.md (not through k2pi's encoders) checks the documentation.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import k2pi
from k2pi.recording import (
    COMPASS_DTYPE,
    GPS_DTYPE,
    ODOMETER_DTYPE,
    TRUTH_DTYPE,
    BeatFrame,
    Odometer,
    Recording,
    RecordingWriter,
)

AZ = 36  # azimuths per test revolution (small files, fast tests)
N = 64  # samples per ramp


def make_revolution(i: int, seed: int = 7, az: int = AZ, n: int = N) -> SimpleNamespace:
    """A revolution shaped like the simulator's, with known contents."""
    rng = np.random.default_rng([seed, i])
    t = i + np.arange(az) / az
    k = np.arange(100)
    tt = i + k / 100
    return SimpleNamespace(
        index=i,
        t_s=t,
        encoder_angle_rad=np.arange(az) * 2 * np.pi / az,
        beats=rng.integers(-2048, 2048, (az, 2, n)).astype(np.int16),
        true_pose=np.column_stack([3 * t, -t, np.sin(t)]),
        odometer=np.array(list(zip(tt, np.full(100, 0.03) + 1e-4 * k)), dtype=ODOMETER_DTYPE),
        compass=np.array(list(zip(i + np.arange(10) / 10, np.linspace(0, 1, 10))),
                         dtype=COMPASS_DTYPE),
        gps=np.array([(i + 0.5, 3.0 * i + 0.1, -1.0 * i)], dtype=GPS_DTYPE),
        truth=np.array(list(zip(tt, 3 * tt, -tt, np.sin(tt))), dtype=TRUTH_DTYPE),
    )


def write_run(path: Path, revs: int = 4, **kw) -> list[SimpleNamespace]:
    out = [make_revolution(i) for i in range(revs)]
    with RecordingWriter(path, k2pi.RadarConfig(), metadata={"scenario": "unit"}, **kw) as w:
        for r in out:
            w.write_revolution(r)
    return out


def key(e) -> tuple:
    """A comparable identity of one read-back message (payload included)."""
    m = e.message
    if isinstance(m, BeatFrame):
        return (e.topic, e.log_time_ns, m.t_s, m.encoder_angle_rad, m.revolution,
                m.azimuth_index, m.samples.tobytes())
    if hasattr(m, "rows"):
        return (e.topic, e.log_time_ns, m.revolution, m.rows.tobytes())
    if hasattr(m, "config"):
        return (e.topic, e.log_time_ns, m.config.to_toml())
    return (e.topic, e.log_time_ns, repr(m))


def chunk_table(path: Path) -> list[tuple[int, int]]:
    """(end offset, message count) of each chunk, read with the mcap library's own reader."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            n = sum(isinstance(r, Message) for r in breakup_chunk(chunk, validate_crc=True))
            out.append((ci.chunk_start_offset + ci.chunk_length, n))
    return out


# --- round trip ---------------------------------------------------------------------------------


def test_round_trip_revolutions_match_what_was_written(tmp_path):
    path = tmp_path / "run.mcap"
    revs = write_run(path)
    with Recording(path) as rec:
        assert rec.config == k2pi.RadarConfig()
        assert rec.run_metadata["scenario"] == "unit"
        assert rec.run_metadata["format_version"] == "1"
        got = list(rec.revolutions())
        assert rec.problems == [] and rec.complete
    assert [g.index for g in got] == [0, 1, 2, 3]
    for g, r in zip(got, revs):
        assert g.beats.dtype == np.int16 and g.beats.shape == (AZ, 2, N)
        np.testing.assert_array_equal(g.beats, r.beats)
        np.testing.assert_array_equal(g.t_s, r.t_s)
        np.testing.assert_array_equal(g.encoder_angle_rad, r.encoder_angle_rad)
        np.testing.assert_array_equal(g.true_pose, r.true_pose)  # exact: /truth/radar_pose
        np.testing.assert_array_equal(g.azimuth_index, np.arange(AZ))
        for name in ("odometer", "compass", "gps", "truth"):
            assert getattr(g, name).dtype == getattr(r, name).dtype
            np.testing.assert_array_equal(getattr(g, name), getattr(r, name))
        assert g.config == k2pi.RadarConfig()


def test_one_revolution_by_index(tmp_path):
    path = tmp_path / "run.mcap"
    revs = write_run(path, revs=3)
    rec = Recording(path)
    np.testing.assert_array_equal(rec.revolution(2).beats, revs[2].beats)
    with pytest.raises(k2pi.RecordingError, match="no revolution 7"):
        rec.revolution(7)


def test_whole_streams_as_structured_arrays(tmp_path):
    path = tmp_path / "run.mcap"
    revs = write_run(path, revs=3)
    rec = Recording(path)
    np.testing.assert_array_equal(rec.odometer(), np.concatenate([r.odometer for r in revs]))
    np.testing.assert_array_equal(rec.compass(), np.concatenate([r.compass for r in revs]))
    np.testing.assert_array_equal(rec.gps(), np.concatenate([r.gps for r in revs]))
    np.testing.assert_array_equal(rec.truth(), np.concatenate([r.truth for r in revs]))
    assert rec.odometer().dtype.names == ("t_s", "distance_m")
    s = rec.summary()
    assert s.complete and s.problems == []
    assert s.messages_by_topic["/radar/beat_frame"] == 3 * AZ
    assert s.messages_by_topic["/vehicle/odometer"] == 300
    assert s.messages_by_topic["/radar/config"] == 1


def test_messages_are_typed_filterable_and_time_ordered(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, revs=2)
    rec = Recording(path)
    odo = list(rec.messages(topics=["/vehicle/odometer"]))
    assert len(odo) == 200 and all(isinstance(e.message, Odometer) for e in odo)
    assert all(e.log_time_ns == round(e.message.t_s * 1e9) for e in odo)
    times = [e.log_time_ns for e in rec if e.topic != "/truth/radar_pose"]
    assert times == sorted(times)


def test_the_mcap_library_reads_it_too(tmp_path):
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader

    path = tmp_path / "run.mcap"
    write_run(path, revs=2)
    ours = [key(e) for e in Recording(path)]
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert {"/radar/beat_frame", "/vehicle/odometer", "/radar/config"} <= topics
        assert summary.statistics.message_count == len(ours)
        theirs = [(ch.topic, m.log_time) for _s, ch, m in reader.iter_messages(log_time_order=False)]
    assert theirs == [k[:2] for k in ours]
    with open(path, "rb") as f:
        n = sum(type(r).__name__ == "Message" for r in StreamReader(f, validate_crcs=True).records)
    assert n == len(ours)


def test_same_input_gives_byte_identical_files(tmp_path):
    write_run(tmp_path / "a.mcap")
    write_run(tmp_path / "b.mcap")
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_zstd_compression_round_trip(tmp_path):
    path = tmp_path / "z.mcap"
    revs = write_run(path, revs=2, compression="zstd")
    got = list(Recording(path).revolutions())
    np.testing.assert_array_equal(got[1].beats, revs[1].beats)


def test_range_spectra_and_config_changes(tmp_path):
    path = tmp_path / "spec.mcap"
    cfg2 = k2pi.RadarConfig(beamwidth_3db_deg=3.0)
    vals = np.arange(200, dtype=np.uint8)
    with RecordingWriter(path, k2pi.RadarConfig(), source="radar",
                         time_origin_unix_ns=1_700_000_000_000_000_000) as w:
        for rev in range(3):
            if rev == 2:
                w.write_config(2.0, cfg2)
            for a in range(4):
                t = rev + a / 4
                w.write_range_spectrum(t, a * np.pi / 2, vals, rev, a, range_first_m=3.0,
                                       range_step_m=0.5, db_per_count=0.5, db_offset=-10.0)
    rec = Recording(path)
    assert rec.time_origin_unix_ns == 1_700_000_000_000_000_000
    revs = list(rec.revolutions())
    assert [r.index for r in revs] == [0, 1, 2]
    r = revs[1]
    assert r.beats.shape[0] == 0 and r.spectra.shape == (4, 200) and r.spectra.dtype == np.float32
    np.testing.assert_allclose(r.spectra[0], -10.0 + 0.5 * np.arange(200))
    np.testing.assert_allclose(r.range_axis_m, 3.0 + 0.5 * np.arange(200))
    np.testing.assert_array_equal(r.t_s, 1 + np.arange(4) / 4)
    assert np.isnan(r.true_pose).all()  # a real drive: no ground truth, said so
    assert revs[0].config == k2pi.RadarConfig() and revs[2].config == cfg2
    first = next(iter(rec.messages(["/radar/range_spectrum"])))
    assert first.log_time_ns == 1_700_000_000_000_000_000


def test_true_pose_is_interpolated_from_truth_when_no_radar_pose(tmp_path):
    path = tmp_path / "interp.mcap"
    r = make_revolution(0)
    r.true_pose = None
    with RecordingWriter(path, k2pi.RadarConfig()) as w:
        w.write_revolution(r)
        w.write_truth(1.0, 3.0, -1.0, np.sin(1.0))
    got = next(Recording(path).revolutions())
    t = make_revolution(0).t_s
    # truth is linear in x, y: interpolation is exact there; sin(t) to O(dt^2).
    np.testing.assert_allclose(got.true_pose[:, 0], 3 * t, atol=1e-12)
    np.testing.assert_allclose(got.true_pose[:, 1], -t, atol=1e-12)
    np.testing.assert_allclose(got.true_pose[:, 2], np.sin(t), atol=2e-5)


# --- streamed writing, truncation, crash ----------------------------------------------------------


def test_writer_streams_chunks_to_disk_while_running(tmp_path):
    path = tmp_path / "live.mcap"
    w = RecordingWriter(path, k2pi.RadarConfig())
    sizes = []
    for i in range(3):
        w.write_revolution(make_revolution(i))
        sizes.append(path.stat().st_size)
    # Still open: what is on disk already reads back (all but the chunk being filled).
    rec = Recording(path)
    got = [e.message.revolution for e in rec.messages(["/radar/beat_frame"])]
    assert got[: 2 * AZ] == [0] * AZ + [1] * AZ
    assert any(p.kind == "truncated" for p in rec.problems) and not rec.complete
    w.close()
    assert sizes[0] < sizes[1] < sizes[2]  # written as it goes, not at close
    assert Recording(path).summary().complete


def test_truncated_anywhere_reads_a_prefix_up_to_the_last_complete_chunk(tmp_path):
    path = tmp_path / "full.mcap"
    write_run(path, revs=4, chunk_span_s=0.25)
    data = path.read_bytes()
    full = [key(e) for e in Recording(path)]
    chunks = chunk_table(path)
    assert len(chunks) >= 12
    rng = np.random.default_rng(3)
    offsets = {8, 9, 30, len(data) - 1, len(data) - 8}
    for end, _n in chunks:
        offsets |= {end - 1, end, end + 1}
    offsets |= set(rng.integers(8, len(data), 40).tolist())
    cut_path = tmp_path / "cut.mcap"
    for off in sorted(offsets):
        cut_path.write_bytes(data[:off])
        rec = Recording(cut_path)
        got = [key(e) for e in rec]
        assert got == full[: len(got)], f"cut at {off}: not a prefix"
        complete_chunks = [n for end, n in chunks if end <= off]
        assert len(got) >= sum(complete_chunks), f"cut at {off}: lost a complete chunk"
        if off < len(data) - 8:
            assert rec.problems and rec.problems[-1].kind == "truncated", off
        revs = list(rec.revolutions())  # never raises on a cut file
        assert sum(r.beats.shape[0] for r in revs) == sum(
            1 for k in got if k[0] == "/radar/beat_frame")


CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    import k2pi
    w = k2pi.RecordingWriter(sys.argv[1], k2pi.RadarConfig(), source="test",
                             flush_interval_s=0.25, chunk_span_s=100.0)
    t0 = time.monotonic()
    i = 0
    while True:
        t = time.monotonic() - t0
        w.write_beat_frame(t, 0.0, np.full((2, 16), i % 30000, np.int16), i // 360, i % 360)
        w.write_odometer(t, i * 1e-3)
        print(i, repr(t), flush=True)
        i += 1
        time.sleep(0.002)
    """
)


def test_sigkill_loses_at_most_the_last_second(tmp_path):
    script = tmp_path / "writer.py"
    script.write_text(CHILD)
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE,
                            text=True)
    last_i, last_t = -1, 0.0
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            last_i, last_t = int(line.split()[0]), float(line.split()[1])
            if last_t >= 2.0:
                break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    rec = Recording(path)
    frames = [e.message for e in rec.messages(["/radar/beat_frame"])]
    odo = [e.message for e in rec.messages(["/vehicle/odometer"])]
    assert not rec.complete and rec.problems[-1].kind == "truncated"
    assert frames, "nothing readable after SIGKILL"
    # Everything read is intact and in order: frame i holds the value i, odometer i*1e-3.
    for j, f in enumerate(frames):
        assert (f.samples == j % 30000).all() and f.azimuth_index == j % 360
    assert [round(o.distance_m * 1e3) for o in odo] == list(range(len(odo)))
    assert frames[-1].t_s >= last_t - 1.0, (frames[-1].t_s, last_t)


IDLE_CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    import k2pi
    w = k2pi.RecordingWriter(sys.argv[1], k2pi.RadarConfig(), source="test",
                             flush_interval_s=0.3, chunk_span_s=100.0, background_flush=True)
    for i in range(50):
        w.write_odometer(i * 0.001, float(i))
    print("idle", flush=True)
    time.sleep(60)  # the input stops: only the background flusher can save the burst
    """
)


def test_background_flush_saves_a_burst_before_the_input_goes_idle(tmp_path):
    script = tmp_path / "idle.py"
    script.write_text(IDLE_CHILD)
    path = tmp_path / "idle.mcap"
    proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "idle"
        proc.wait(timeout=1.0)  # the writer sits idle for 1 s (> 0.3 s flush interval)
    except subprocess.TimeoutExpired:
        pass
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
    odo = Recording(path).odometer()
    np.testing.assert_array_equal(odo["distance_m"], np.arange(50.0))


# --- corruption ----------------------------------------------------------------------------------


def _chunk_starts(path: Path) -> list[int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [ci.chunk_start_offset for ci in make_reader(f).get_summary().chunk_indexes]


def test_a_corrupt_frame_is_reported_and_skipped_and_nothing_else_lost(tmp_path):
    path = tmp_path / "run.mcap"
    revs = write_run(path, revs=3)
    data = bytearray(path.read_bytes())
    # Damage one sample of revolution 1, azimuth 5 (find its frame by its unique bytes).
    target = revs[1].beats[5].tobytes()
    at = data.find(target)
    assert at > 0 and data.find(target, at + 1) < 0
    data[at + 100] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rec = Recording(bad)
    got = list(rec.revolutions())
    kinds = {p.kind for p in rec.problems}
    assert "corrupt-chunk" in kinds and "corrupt-message" in kinds
    assert [g.index for g in got] == [0, 1, 2]
    np.testing.assert_array_equal(got[0].beats, revs[0].beats)
    np.testing.assert_array_equal(got[2].beats, revs[2].beats)
    np.testing.assert_array_equal(got[0].odometer, revs[0].odometer)
    g = got[1]
    assert list(g.azimuth_index) == [a for a in range(AZ) if a != 5]
    np.testing.assert_array_equal(g.beats, np.delete(revs[1].beats, 5, axis=0))
    np.testing.assert_array_equal(g.t_s, np.delete(revs[1].t_s, 5))
    # The damaged chunk's JSON messages cannot be verified: dropped, and said so.
    assert any("unverifiable" in p.detail for p in rec.problems)


def test_a_broken_chunk_header_resynchronises_on_the_next_chunk(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, revs=4)
    full = [key(e) for e in Recording(path)]
    starts = _chunk_starts(path)
    data = bytearray(path.read_bytes())
    victim = starts[2]
    data[victim + 1 : victim + 9] = struct.pack("<Q", 2**40)  # absurd record length
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rec = Recording(bad)
    got = [key(e) for e in rec]
    assert any(p.kind == "corrupt-record" and p.offset == victim for p in rec.problems)
    # Before the damage: all there. After: the following chunks are all there again.
    lost = [k for k in full if k not in got]
    assert got == [k for k in full if k not in lost]
    assert lost and all(k[0] != "/radar/config" for k in lost)
    revs_got = {k[4] for k in got if k[0] == "/radar/beat_frame"}
    assert 0 in revs_got and 3 in revs_got


def test_a_corrupt_compressed_chunk_is_lost_alone(tmp_path):
    path = tmp_path / "z.mcap"
    write_run(path, revs=3, compression="zstd")
    full = [key(e) for e in Recording(path)]
    starts = _chunk_starts(path)
    data = bytearray(path.read_bytes())
    data[starts[2] + 200] ^= 0x5A
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rec = Recording(bad)
    got = [key(e) for e in rec]
    assert any(p.kind == "corrupt-chunk" for p in rec.problems)
    assert set(got) < set(full)
    assert got == [k for k in full if k in set(got)]
    assert got[0][0] == "/radar/config"


# --- bad files and bad input ---------------------------------------------------------------------


def test_not_mcap_is_an_error_naming_the_file(tmp_path):
    p = tmp_path / "notes.txt"
    p.write_text("hello, this is not a recording at all")
    with pytest.raises(k2pi.RecordingError, match="notes.txt"):
        Recording.open(p)
    e = tmp_path / "empty.mcap"
    e.write_bytes(b"")
    with pytest.raises(k2pi.RecordingError, match="empty.mcap"):
        Recording(e)
    with pytest.raises(k2pi.RecordingError, match="missing.mcap"):
        Recording(tmp_path / "missing.mcap")
    assert issubclass(k2pi.RecordingError, ValueError)
    # MCAP magic but cut before any chunk: opens (it is a recording, cut short), says so.
    full = tmp_path / "full.mcap"
    write_run(full, revs=1)
    stub = tmp_path / "stub.mcap"
    stub.write_bytes(full.read_bytes()[:40])
    rec = Recording(stub)
    assert list(rec) == [] and rec.problems[-1].kind == "truncated"
    with pytest.raises(k2pi.RecordingError, match="stub.mcap holds no readable /radar/config"):
        rec.config


def test_mcap_without_k2pi_channels_is_refused(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "other.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("geometry_msgs/Point", "jsonschema", b"{}")
        cid = w.register_channel("/point", "json", sid)
        w.add_message(cid, 1, b'{"x": 1}', 1)
        w.finish()
    with pytest.raises(k2pi.RecordingError, match="other.mcap.*not a k2pi recording"):
        Recording(p)


def test_writer_rejects_bad_input_by_name(tmp_path):
    with RecordingWriter(tmp_path / "w.mcap", k2pi.RadarConfig()) as w:
        with pytest.raises(TypeError, match="int16, float32 or complex64"):
            w.write_beat_frame(0.0, 0.0, np.zeros((2, 8), np.float64), 0, 0)
        with pytest.raises(k2pi.RecordingError, match=r"shape \(2, samples_per_ramp\)"):
            w.write_beat_frame(0.0, 0.0, np.zeros((3, 8), np.int16), 0, 0)
        with pytest.raises(k2pi.RecordingError, match="NaN"):
            w.write_beat_frame(0.0, 0.0, np.full((2, 8), np.nan, np.float32), 0, 0)
        with pytest.raises(k2pi.RecordingError, match="distance_m must be finite"):
            w.write_odometer(0.0, float("nan"))
        with pytest.raises(k2pi.RecordingError, match="t_s must be finite"):
            w.write_beat_frame(float("inf"), 0.0, np.zeros((2, 8), np.int16), 0, 0)
        with pytest.raises(k2pi.RecordingError, match="unknown topic"):
            w.write_raw("/nope", 0.0, b"")
        with pytest.raises(k2pi.RecordingError, match="beats must be"):
            w.write_revolution(SimpleNamespace(index=0, t_s=np.zeros(2),
                                               encoder_angle_rad=np.zeros(2),
                                               beats=np.zeros((2, 8), np.int16)))
    with pytest.raises(k2pi.RecordingError, match="compression"):
        RecordingWriter(tmp_path / "c.mcap", k2pi.RadarConfig(), compression="gzip")
    with pytest.raises(k2pi.RecordingError, match="cannot create"):
        RecordingWriter(tmp_path / "no" / "dir.mcap", k2pi.RadarConfig())


# --- the documented layout, written without k2pi ---------------------------------------------------


def test_a_recording_written_by_another_tool_from_the_docs(tmp_path):
    """Writes a recording with plain ``mcap`` and ``struct`` exactly as docs/recording.md says."""
    from mcap.writer import Writer

    p = tmp_path / "foreign.mcap"
    samples = (np.arange(2 * 32, dtype="<i2") - 32).reshape(2, 32)
    with open(p, "wb") as f:
        w = Writer(f)  # default: zstd chunks, channels inside chunks
        w.start(profile="k2pi", library="another tool")
        ids = {}
        for topic, schema, enc, menc in [
            ("/radar/config", "k2pi.RadarConfig", "jsonschema", "json"),
            ("/radar/beat_frame", "k2pi.BeatFrame", "k2pi-binary-v1", "k2pi-binary-v1"),
            ("/vehicle/odometer", "k2pi.Odometer", "jsonschema", "json"),
            ("/vehicle/compass", "k2pi.Compass", "jsonschema", "json"),
        ]:
            ids[topic] = w.register_channel(topic, menc, w.register_schema(schema, enc, b"{}"))
        cfg = k2pi.RadarConfig(samples_per_ramp=32, sample_rate_hz=32000.0,
                               range_max_m=15.0).to_dict()
        w.add_message(ids["/radar/config"], 0, json.dumps({"t_s": 0.0, "config": cfg}).encode(), 0)
        for az in range(3):
            t = az * 0.01
            head = struct.pack("<4sHHIHBBIIdd", b"K2BF", 1, 40, 0, az, 1, 2, 32, 0, t, az * 0.5)
            body = head + samples.tobytes()
            msg = body + struct.pack("<I", zlib.crc32(body))
            w.add_message(ids["/radar/beat_frame"], int(t * 1e9), msg, int(t * 1e9))
        w.add_message(ids["/vehicle/odometer"], 5, b'{"t_s": 0.005, "distance_m": 0.25}', 5)
        w.add_message(ids["/vehicle/compass"], 6, b'{"t_s": 0.006, "heading_rad": 1.5}', 6)
        w.finish()
    rec = Recording(p)
    assert rec.config.samples_per_ramp == 32
    (rev,) = list(rec.revolutions())
    assert rec.problems == []
    assert rev.beats.shape == (3, 2, 32)
    np.testing.assert_array_equal(rev.beats[2], samples)
    np.testing.assert_array_equal(rev.encoder_angle_rad, [0.0, 0.5, 1.0])
    assert rev.odometer.tolist() == [(0.005, 0.25)]
    assert rev.compass.tolist() == [(0.006, 1.5)]
    assert rev.gps.shape == (0,) and rev.gps.dtype == GPS_DTYPE


def test_memory_stays_flat_however_long_the_run(tmp_path):
    """Writing and reading 7x more revolutions needs no more memory (tracemalloc peaks)."""
    import tracemalloc

    base = make_revolution(0, az=36, n=512)
    base.compass = base.gps = base.truth = None

    def peaks(n: int) -> tuple[int, int]:
        path = tmp_path / f"m{n}.mcap"
        tracemalloc.start()
        with RecordingWriter(path, k2pi.RadarConfig()) as w:
            for i in range(n):
                base.index = i
                base.t_s = i + np.arange(36) / 36
                base.true_pose = np.zeros((36, 3))
                base.odometer = np.array([(i + k / 100, 0.01) for k in range(100)],
                                         dtype=ODOMETER_DTYPE)
                w.write_revolution(base)
        write_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        tracemalloc.start()
        count = sum(1 for _ in Recording(path).revolutions())
        read_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert count == n
        return write_peak, read_peak

    peaks(3)  # warm up imports and caches
    w_short, r_short = peaks(10)
    w_long, r_long = peaks(70)
    # A revolution here is ~75 kB of messages; what may grow is the writer's MCAP chunk
    # index (one small entry per chunk, written in the summary): < 2 kB per revolution.
    assert (w_long - w_short) / 60 < 2048, (w_short, w_long)
    assert r_long < 1.25 * r_short + 65536, (r_short, r_long)


# --- property: any single damaged byte costs at most the chunk it is in -------------------------

_FLIP_BASE: dict[str, object] = {}


def _flip_base(tmp_dir: Path):
    if not _FLIP_BASE:
        path = tmp_dir / "flip_base.mcap"
        write_run(path, revs=2, chunk_span_s=0.3)
        _FLIP_BASE["data"] = path.read_bytes()
        _FLIP_BASE["full"] = [key(e) for e in Recording(path)]
        from mcap.data_stream import ReadDataStream
        from mcap.reader import make_reader
        from mcap.records import Chunk, Message
        from mcap.stream_reader import breakup_chunk

        spans = []
        with open(path, "rb") as f:
            for ci in make_reader(f).get_summary().chunk_indexes:
                f.seek(ci.chunk_start_offset + 9)
                recs = breakup_chunk(Chunk.read(ReadDataStream(f)))
                n = sum(isinstance(r, Message) for r in recs)
                spans.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, n))
        _FLIP_BASE["spans"] = spans
    return _FLIP_BASE["data"], _FLIP_BASE["full"], _FLIP_BASE["spans"]


def test_any_flipped_byte_loses_at_most_its_chunk_and_is_reported(tmp_path_factory):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    tmp = tmp_path_factory.mktemp("flip")
    data, full, spans = _flip_base(tmp)
    # Message ordinal ranges of each chunk (messages are numbered in file order).
    ranges, first = [], 0
    for start, end, n in spans:
        ranges.append((start, end, first, first + n))
        first += n
    assert first == len(full)
    where = {k: i for i, k in enumerate(full)}
    assert len(where) == len(full)
    target = tmp / "flipped.mcap"

    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
    @given(offset=st.integers(8, len(data) - 1), mask=st.integers(1, 255))
    def check(offset, mask):
        buf = bytearray(data)
        buf[offset] ^= mask
        target.write_bytes(bytes(buf))
        rec = Recording(target)
        got = [key(e) for e in rec]
        # In order, nothing invented, and the survivors are exactly the originals.
        idx = [where.get(k, -1) for k in got]
        assert -1 not in idx, f"flip at {offset} produced a message not in the original"
        assert idx == sorted(set(idx)), f"flip at {offset}: order changed or duplicated"
        lost = set(range(len(full))) - set(idx)
        if lost:
            assert rec.problems, f"flip at {offset} lost {len(lost)} messages silently"
            home = [(a, b) for s, e, a, b in ranges if s <= offset < e]
            assert home, f"flip at {offset} outside any chunk lost messages"
            a, b = home[0]
            assert all(a <= i < b for i in lost), f"flip at {offset} lost beyond its chunk"

    check()

"""``k2pi serve --loop N``: a recording replayed N times in a row, each pass shifted in time by
the recording's span, so a closed-loop drive becomes a drive N times as long (an hour-long
stream from one simulated park lap). Checked on a recording of spectra and one of beat frames:
every pass is the recording itself, shifted; times keep increasing; the odometer adds up."""

from __future__ import annotations

import k2pi
import numpy as np
import pytest
from k2pi.cli import main
from k2pi.link.replay import looped_revolutions, open_replay, recording_events
from k2pi.link.sensors_server import SimSensorEncoder
from k2pi.recording import Recording, RecordingWriter

AZ, BINS = 36, 40


def write_spectra_run(path, n_rev=3):
    cfg = k2pi.RadarConfig(azimuths_per_revolution=AZ)
    rng = np.random.default_rng(5)
    spectra = rng.uniform(0, 120, (n_rev, AZ, BINS)).astype(np.float32)
    with RecordingWriter(path, cfg, source="radar", time_origin_unix_ns=1) as w:
        for r in range(n_rev):
            for a in range(AZ):
                t = 0.25 + r + a / AZ
                w.write_range_spectrum(t, a * 2 * np.pi / AZ, spectra[r, a], r, a, 3.0, 0.5)
                if a % 4 == 0:
                    w.write_odometer(t + 0.001, 0.05)
            w.write_compass(0.25 + r + 0.5, 0.1 * r)
    return spectra


def test_each_pass_is_the_recording_shifted_by_its_span(tmp_path):
    path = tmp_path / "spectra.mcap"
    spectra = write_spectra_run(path)
    with Recording(path) as rec:
        once = list(rec.revolutions())
        _cfg, revs, is_spectra, _proc = open_replay(rec)
        assert is_spectra
        looped = list(looped_revolutions(revs, rec, 3))
    n = len(once)
    assert n == 3 and len(looped) == 3 * n
    assert [r.index for r in looped] == list(range(3 * n))
    span = 3.0  # first azimuth 0.25 → last azimuth 3.25 − 1/AZ + one dwell
    for k in range(3):
        for j in range(n):
            a, b = once[j], looped[k * n + j]
            np.testing.assert_array_equal(b.spectra, spectra[j])
            np.testing.assert_allclose(b.spectrum_t_s, a.spectrum_t_s + k * span, atol=1e-9)
            np.testing.assert_allclose(b.odometer["t_s"], a.odometer["t_s"] + k * span,
                                       atol=1e-9)
            np.testing.assert_array_equal(b.odometer["distance_m"], a.odometer["distance_m"])
            np.testing.assert_allclose(b.compass["t_s"], a.compass["t_s"] + k * span, atol=1e-9)
    t = np.concatenate([r.spectrum_t_s for r in looped])
    assert np.all(np.diff(t) > 0)
    # The events served: azimuths and sensor lines in time order across the pass boundaries.
    with Recording(path) as rec:
        _cfg, revs, _s, _p = open_replay(rec)
        ev = list(recording_events(looped_revolutions(revs, rec, 2), spectra=True,
                                   sensors=SimSensorEncoder(1.7e9)))
    te = np.array([e.t_s for e in ev])
    assert np.all(np.diff(te) >= 0)
    assert sum(1 for e in ev if hasattr(e, "encoder_angle_rad")) == 2 * 3 * AZ


@pytest.mark.skipif(not hasattr(k2pi, "Simulator"), reason="needs the simulator")
def test_a_simulated_lap_of_beat_frames_loops_with_its_truth(tmp_path):
    path = tmp_path / "beats.mcap"
    sim = k2pi.Simulator("park", seed=2)
    with RecordingWriter(path, sim.config) as w:
        for _ in range(2):
            w.write_revolution(sim.next_revolution())
    with Recording(path) as rec:
        once = list(rec.revolutions())
        _cfg, revs, is_spectra, _proc = open_replay(rec, processor_factory=k2pi.RangeProcessor)
        assert not is_spectra
        looped = list(looped_revolutions(revs, rec, 2))
    assert len(looped) == 4
    span = looped[2].t_s[0] - once[0].t_s[0]
    assert span == pytest.approx(2.0, abs=0.01)  # two revolutions at 1 Hz
    for j in range(2):
        np.testing.assert_array_equal(looped[2 + j].beats, once[j].beats)
        np.testing.assert_allclose(looped[2 + j].truth["t_s"], once[j].truth["t_s"] + span)
        np.testing.assert_array_equal(looped[2 + j].truth["x_m"], once[j].truth["x_m"])


def test_bad_loop_counts_are_refused(tmp_path, capsys):
    path = tmp_path / "spectra.mcap"
    write_spectra_run(path, n_rev=1)
    assert main(["serve", str(path), "--loop", "-1", "--port", "0", "--sensor-port", "-1"]) != 0
    assert "--loop must be ≥ 0" in capsys.readouterr().err
    with Recording(path) as rec:
        _cfg, revs, _s, _p = open_replay(rec)
        with pytest.raises(ValueError, match="passes"):
            list(looped_revolutions(revs, rec, 0))

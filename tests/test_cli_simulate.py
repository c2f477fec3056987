"""``k2pi simulate`` end to end: a real subprocess, a real Simulator, real files."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import k2pi
from k2pi.recording import Recording
from k2pi.trajectory_io import read_tum


def k2pi_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "k2pi.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_simulate_writes_a_recording_equal_to_the_simulator(tmp_path):
    out, truth = tmp_path / "run.mcap", tmp_path / "truth.tum"
    res = k2pi_cli("simulate", "park", "--seed", "3", "--duration", "2", "--out", str(out),
                   "--truth", str(truth))
    assert res.returncode == 0, res.stderr
    assert "2 revolutions" in res.stdout and "run.mcap" in res.stdout
    assert "messages" in res.stdout and "truth.tum" in res.stdout

    rec = Recording(out)
    assert rec.run_metadata["scenario"] == "park" and rec.run_metadata["seed"] == "3"
    got = list(rec.revolutions())
    assert rec.problems == [] and rec.complete
    sim = k2pi.Simulator("park", seed=3)
    assert rec.config == sim.config
    for g in got:
        r = sim.next_revolution()
        assert r is not None and g.index == r.index
        np.testing.assert_array_equal(g.beats, r.beats)
        np.testing.assert_array_equal(g.t_s, r.t_s)
        np.testing.assert_array_equal(g.encoder_angle_rad, r.encoder_angle_rad)
        np.testing.assert_array_equal(g.true_pose, r.true_pose)
        for name in ("odometer", "compass", "gps", "truth"):
            a, b = getattr(g, name), getattr(r, name)
            assert a.dtype.names == b.dtype.names, name
            for f in a.dtype.names:
                np.testing.assert_array_equal(a[f], b[f], err_msg=f"{name}.{f}")
    assert len(got) == 2

    tum = read_tum(truth)
    tr = rec.truth()
    assert len(tum) == len(tr) > 0
    np.testing.assert_allclose(tum["t_s"], tr["t_s"], atol=1e-9)
    np.testing.assert_allclose(tum["x_m"], tr["x_m"], atol=1e-6)
    np.testing.assert_allclose(tum["y_m"], tr["y_m"], atol=1e-6)
    d = (tum["yaw_rad"] - tr["yaw_rad"] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(d).max() < 1e-8

    import io

    att = {name: (media, data) for name, media, data in rec.attachments()}
    assert set(att) == {"scene_points.npy", "scene_walls.npy"}
    points = np.load(io.BytesIO(att["scene_points.npy"][1]))
    np.testing.assert_array_equal(points, sim.scene_points())
    np.testing.assert_array_equal(np.load(io.BytesIO(att["scene_walls.npy"][1])), sim.walls())
    assert att["scene_points.npy"][0] == "application/x-npy"


def test_simulate_same_seed_same_bytes(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for p in (a, b):
        res = k2pi_cli("simulate", "field", "--seed", "1", "--duration", "1", "--out", str(p),
                       "--quiet")
        assert res.returncode == 0, res.stderr
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["nowhere"], "nowhere"),
        (["park", "--duration", "-1"], "--duration"),
        (["park", "--config", "/nonexistent/radar.toml"], "radar.toml"),
    ],
)
def test_simulate_bad_arguments_are_named(tmp_path, args, needle):
    res = k2pi_cli("simulate", *args, "--out", str(tmp_path / "x.mcap"))
    assert res.returncode == 2
    assert needle in res.stderr


def test_simulate_interrupted_leaves_a_complete_recording(tmp_path):
    import signal
    import time

    out = tmp_path / "int.mcap"
    # A shell without job control starts background jobs with SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler: give the child the default disposition so the test
    # does not depend on how the test runner itself was started.
    proc = subprocess.Popen([sys.executable, "-m", "k2pi.cli", "simulate", "park", "--out",
                             str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while (not out.exists() or out.stat().st_size < 3_000_000) and time.monotonic() < deadline:
            time.sleep(0.05)  # until a few revolutions are on disk
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    assert "interrupted after" in stderr
    rec = Recording(out)
    revs = list(rec.revolutions())
    assert rec.complete and rec.problems == [] and len(revs) >= 2
    assert [r.index for r in revs] == list(range(len(revs)))


def _closed(path) -> bool:
    """The MCAP file ends with its magic: the writer has written its footer."""
    with open(path, "rb") as fh:
        fh.seek(0, 2)
        if fh.tell() < 16:
            return False
        fh.seek(-8, 2)
        return fh.read(8) == b"\x89MCAP0\r\n"


def test_a_burst_of_signals_while_stopping_still_leaves_a_complete_recording(tmp_path):
    # Ctrl-C pressed again and again, then a SIGTERM, while the command stops and closes: the
    # first signal asks it to stop between two revolutions, the later ones land in the rest of
    # the loop, the writer's close (summary, footer) and the final prints. With Python's
    # default handler each of them raised KeyboardInterrupt wherever it landed (exit code 1, a
    # traceback, or a truncated file); now they are reported and ignored.
    import signal
    import time

    out = tmp_path / "burst.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "k2pi.cli", "simulate", "park", "--out",
                             str(out), "--truth", str(tmp_path / "t.tum")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    sent = 0
    try:
        deadline = time.monotonic() + 120
        while (not out.exists() or out.stat().st_size < 3_000_000) and time.monotonic() < deadline:
            time.sleep(0.05)
        # Until the recording is closed (its last bytes are the MCAP magic): after that the
        # command restores the default handlers on its way out, and a signal then would end
        # the interpreter wherever it is — not what this test is about.
        end = time.monotonic() + 3.0
        while proc.poll() is None and time.monotonic() < end and not _closed(out):
            # Two different signals back to back (one of a kind could merge with a pending
            # one): on a loaded machine the sleep can outlast the whole close, and a burst of
            # one signal would not test the later ones.
            proc.send_signal(signal.SIGINT)
            proc.send_signal(signal.SIGINT if sent % 5 else signal.SIGTERM)
            sent += 2
            time.sleep(0.002)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert sent >= 2
    # 130 from the command; a signal that arrives after it has closed everything and restored
    # the default handlers may still end the interpreter on its way out (-SIGINT / -SIGTERM).
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted after" in stderr
    rec = Recording(out)
    revs = list(rec.revolutions())
    assert rec.complete and rec.problems == [] and len(revs) >= 2
    assert [r.index for r in revs] == list(range(len(revs)))
    assert len(read_tum(tmp_path / "t.tum")) > 0


def test_stop_on_signals_turns_signals_into_one_stop_request_and_restores_the_handlers():
    import os
    import signal
    import threading

    from k2pi.cli._interrupt import stop_on_signals

    before = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    called = []
    done = threading.Event()

    def stop(reason):
        called.append((reason, threading.current_thread() is threading.main_thread()))
        done.set()

    with stop_on_signals(stop, command="test") as received:
        assert received == []
        os.kill(os.getpid(), signal.SIGINT)   # no KeyboardInterrupt
        os.kill(os.getpid(), signal.SIGTERM)  # no termination
        os.kill(os.getpid(), signal.SIGINT)
        assert done.wait(5.0)
        assert received == ["interrupted", "SIGTERM", "interrupted"]
    assert called == [("interrupted", False)]  # once, and not on the interrupted main thread
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before

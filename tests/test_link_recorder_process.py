"""``RecorderProcess`` (what ``k2pi live --record`` runs): ``k2pi record`` in a child process,
over real loopback sockets. It reports connected before the replay starts, records every
message, stops by itself at the end of the replay (``--once``) with its counts, and when the
process that started it dies it stops too, leaving a closed, readable recording (no orphan)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
from k2pi.link.onboard import Onboard, RadarRow, colossus_configuration
from k2pi.link.recorder import RecorderProcess
from k2pi.link.server import ColossusServer
from k2pi.recording import Recording

AZ, BINS = 36, 30
CFG = colossus_configuration(3.0 + 0.5 * np.arange(BINS), AZ, 1.0)


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (not yet reaped) is gone for our purpose
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_the_child_records_a_replay_to_its_end_and_reports(tmp_path):
    path = tmp_path / "rec.mcap"
    rows = [RadarRow(r + a / AZ, a * 2 * np.pi / AZ, np.full(BINS, 10.0 + r, np.float32))
            for r in range(3) for a in range(AZ)]
    with ColossusServer(CFG, port=0, keepalive_interval_s=0.2) as radar:
        rec = RecorderProcess(path, f"127.0.0.1:{radar.address[1]}", once=True)
        assert rec.start(ready_timeout_s=30.0)  # connected: session up before any data
        assert radar.n_clients == 1
        time.sleep(0.2)
        Onboard(radar, None, t0_unix_s=time.time(), rate=10.0).run(rows)
        time.sleep(0.2)
    out = rec.finish(drain=True)  # the server closed: the child stops by itself
    assert out["exit_code"] == 0 and out["spectra"] == 3 * AZ and out["write_errors"] == 0
    assert out["link"]["sessions"] == 1
    with Recording(path) as r:
        assert r.summary().complete
        assert sum(1 for _ in r.messages(["/radar/range_spectrum"])) == 3 * AZ


def test_the_child_stops_when_its_parent_dies(tmp_path):
    path = tmp_path / "orphan.mcap"
    with ColossusServer(CFG, port=0, keepalive_interval_s=0.2) as radar:
        parent = subprocess.Popen(
            [sys.executable, "-c",
             ("import sys, time\n"
              "from k2pi.link.recorder import RecorderProcess\n"
              f"r = RecorderProcess({str(path)!r}, '127.0.0.1:{radar.address[1]}')\n"
              "print(r.pid if r.start(ready_timeout_s=30.0) else -1, flush=True)\n"
              "time.sleep(120)\n")],
            stdout=subprocess.PIPE, text=True)
        try:
            child = int(parent.stdout.readline())
            assert child > 0 and alive(child)
            rows = [RadarRow(a / AZ, a * 2 * np.pi / AZ, np.full(BINS, 7.0, np.float32))
                    for a in range(AZ)]
            Onboard(radar, None, t0_unix_s=time.time(), rate=10.0).run(rows)
            parent.send_signal(signal.SIGKILL)
            parent.wait(5)
            deadline = time.monotonic() + 10.0
            while alive(child) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert not alive(child)  # it noticed (within 0.5 s) and stopped
        finally:
            parent.stdout.close()
            if parent.poll() is None:
                parent.kill()
                parent.wait(5)
    with Recording(path) as r:
        assert r.summary().complete  # stopped properly: footer written
        assert sum(1 for _ in r.messages(["/radar/range_spectrum"])) == AZ

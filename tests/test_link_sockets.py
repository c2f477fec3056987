"""The Colossus client and server over real loopback sockets: a normal session, the server
vanishing mid-frame, a stalled connection, a client that never reads, a 4th client,
reconnection with back-off, a clean stop, and a short multi-client load run.

Every loop is bounded (max_connects / max_revolutions / timeouts); ports are ephemeral."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from k2pi.link.client import ColossusClient
from k2pi.link.colossus import (
    ColossusParser,
    Configuration,
    FftData,
    StartFftData,
    encode,
)
from k2pi.link.server import ColossusServer, PowerQuantiser, encoder_count, serve_rows

AZ = 36
BINS = 50
ENC = 5760
CFG = Configuration(AZ, 10000, BINS, ENC, 1000, AZ, 1.0, 3.0)
T0 = 1_700_000_000.0


def rows(n_rev, t_start=0.0):
    """Synthetic spectra: bin b of azimuth a holds (a + b + rev) mod 100 dB."""
    for r in range(n_rev):
        for a in range(AZ):
            t = t_start + r + a / AZ
            yield t, a * 2 * np.pi / AZ, ((np.arange(BINS) + a + r) % 100).astype(np.float32)


def consume(client, out, **kw):
    th = threading.Thread(target=lambda: out.extend(client.revolutions(**kw)), daemon=True)
    th.start()
    return th


def wait_for(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_session_delivers_revolutions_with_content_and_time():
    with ColossusServer(CFG, port=0, keepalive_interval_s=0.05) as srv:
        client = ColossusClient(*srv.address, bit_depth=8, idle_timeout_s=2.0)
        out = []
        th = consume(client, out, max_revolutions=3, max_connects=1)
        assert wait_for(lambda: srv.n_clients == 1)
        time.sleep(0.1)  # let start_fft_data arrive
        serve_rows(srv, rows(5), t0_unix_s=T0, rate=50.0)
        th.join(5)
    assert len(out) == 3 and all(len(r) == AZ and not r.partial for r in out)
    q = PowerQuantiser(8)
    for i, rev in enumerate(out):
        r = rev.index
        expected = q.to_counts(((np.arange(BINS)[None, :] + np.arange(AZ)[:, None] + r) % 100
                                ).astype(np.float32))
        np.testing.assert_array_equal(rev.bins, expected)
        np.testing.assert_allclose(rev.t_unix_s, T0 + r + np.arange(AZ) / AZ, atol=1e-6)
        np.testing.assert_array_equal(rev.azimuth, np.arange(AZ) * (ENC // AZ))
        assert rev.lost_packets == 0
    assert client.stats.keep_alives >= 1 and client.stats.parser.dropped == 0


def test_quantiser_documented_scaling():
    q8, q16 = PowerQuantiser(8, floor_db=0.0), PowerQuantiser(16, floor_db=-20.0)
    assert PowerQuantiser(8).to_counts(np.array([-40.0, 87.5]))[1] == 255
    np.testing.assert_array_equal(q8.to_counts(np.array([-3, 0, 0.74, 60.0, 200, np.nan])),
                                  [0, 0, 1, 120, 255, 0])
    assert q16.to_counts(np.array([-20.0 + 1.0]))[0] == 256
    x = np.linspace(0, 120, 50, dtype=np.float32)
    assert np.max(np.abs(q8.to_db(q8.to_counts(x)) - x)) <= 0.25 + 1e-6
    assert encoder_count(-1e-9, ENC) == 0 and encoder_count(np.pi, ENC) == ENC // 2


class FakeRadar:
    """A scripted radar on a raw socket: ``script(conn)`` per accepted connection."""

    def __init__(self, scripts):
        self.ls = socket.socket()
        self.ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.ls.bind(("127.0.0.1", 0))
        self.ls.listen(4)
        self.ls.settimeout(5.0)
        self.address = self.ls.getsockname()
        self.scripts = list(scripts)
        self.errors = []
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        workers = []
        for script in self.scripts:
            try:
                conn, _ = self.ls.accept()
            except OSError as exc:
                self.errors.append(exc)
                return
            w = threading.Thread(target=self._serve, args=(script, conn), daemon=True)
            w.start()
            workers.append(w)
        self.ls.close()
        for w in workers:
            w.join(5)

    @staticmethod
    def _serve(script, conn):
        try:
            script(conn)
        except OSError:
            pass
        finally:
            conn.close()


def fft_frames(n, start_sweep=0, start_az=0):
    return [encode(FftData((start_sweep + i) & 0xFFFF, ((start_az + i) % AZ) * (ENC // AZ),
                           int(T0), 0, bytes([i % 256]) * BINS)) for i in range(n)]


def wait_start(conn):
    p = ColossusParser()
    conn.settimeout(3.0)
    while True:
        data = conn.recv(4096)
        if not data:
            return False
        p.feed(data)
        if any(isinstance(m, StartFftData) for m in p.messages()):
            return True


def test_server_vanishing_mid_frame_then_reconnect():
    def dies_mid_frame(conn):
        conn.sendall(encode(CFG))
        wait_start(conn)
        frames = fft_frames(AZ + 10)  # one whole revolution, part of the next
        conn.sendall(b"".join(frames) + frames[0][:30])  # then half a frame, and gone

    def healthy(conn):
        conn.sendall(encode(CFG))
        wait_start(conn)
        conn.sendall(b"".join(fft_frames(2 * AZ + 1, start_sweep=1000)))
        time.sleep(0.3)

    radar = FakeRadar([dies_mid_frame, healthy])
    client = ColossusClient(*radar.address, idle_timeout_s=2.0, backoff_initial_s=0.05)
    revs = list(client.revolutions(max_revolutions=3, max_connects=2))
    radar.th.join(5)
    assert len(revs) == 3  # 1 from the first session, 2 from the second
    assert client.stats.connects == 2 and client.stats.disconnects >= 1
    assert client.stats.assembler.discarded_azimuths == 10  # partial revolution thrown away
    assert all(r.lost_packets == 0 for r in revs)
    assert client.stats.parser.dropped == 0  # the torn frame was never completed


def test_stalled_connection_is_dropped_and_retried():
    def stalls(conn):
        conn.sendall(encode(CFG))
        time.sleep(1.5)  # no keep-alive, nothing

    radar = FakeRadar([stalls, stalls])
    client = ColossusClient(*radar.address, idle_timeout_s=0.3, backoff_initial_s=0.05)
    t = time.monotonic()
    msgs = list(client.messages(max_connects=2))
    elapsed = time.monotonic() - t
    radar.th.join(5)
    assert client.stats.idle_timeouts == 2 and client.stats.connects == 2
    assert [type(m).__name__ for m in msgs] == ["Configuration", "Configuration"]
    assert elapsed < 1.5  # it did not wait for the radar to hang up


def test_refused_and_absent_server_back_off():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens here
    client = ColossusClient("127.0.0.1", port, backoff_initial_s=0.02, backoff_max_s=0.08)
    t = time.monotonic()
    assert list(client.messages(max_connects=4)) == []
    assert client.stats.connect_failures == 4
    assert time.monotonic() - t >= 0.02 + 0.04 + 0.08  # doubled, then capped


def test_client_that_never_reads_does_not_stall_the_others():
    # Each client's backlog is 512 frames (≈ 0.35 s of this stream): enough that the good
    # client, a Python thread, survives being descheduled on a loaded machine (with 64 it lost
    # frames at load 7), while the lazy client, whose socket buffers hold only ≈ 40 KB, is
    # offered 60 revolutions (≈ 190 KB) and overflows its backlog whatever the load.
    with ColossusServer(CFG, port=0, queue_frames=512, send_timeout_s=0.5,
                        send_buffer_bytes=16384, keepalive_interval_s=0.2) as srv:
        lazy = socket.socket()
        lazy.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        lazy.connect(srv.address)
        lazy.sendall(encode(StartFftData()))  # asks for data, then never reads
        good = ColossusClient(*srv.address, idle_timeout_s=2.0)
        out = []
        th = consume(good, out, max_revolutions=15, max_connects=1)
        assert wait_for(lambda: srv.n_clients == 2)
        time.sleep(0.1)
        serve_rows(srv, rows(60), t0_unix_s=T0, rate=40.0)
        th.join(10)
        too_slow = wait_for(lambda: srv.stats.clients_too_slow >= 1, 5.0)
        lazy.close()
    assert len(out) == 15 and all(r.lost_packets == 0 for r in out)
    assert srv.stats.frames_dropped > 0  # the lazy client's: the good one lost nothing
    assert too_slow and srv.stats.clients_disconnected >= 1


def test_fourth_client_is_refused_cleanly_and_slots_are_reused():
    with ColossusServer(CFG, port=0, keepalive_interval_s=0.1) as srv:
        socks = []
        for _ in range(3):
            s = socket.create_connection(srv.address, timeout=2.0)
            s.recv(22 + 20)  # the configuration arrives at once
            socks.append(s)
        assert wait_for(lambda: srv.n_clients == 3)
        fourth = socket.create_connection(srv.address, timeout=2.0)
        assert fourth.recv(100) == b""  # closed without a byte
        fourth.close()
        assert srv.stats.clients_refused == 1 and srv.n_clients == 3
        socks.pop().close()
        assert wait_for(lambda: srv.n_clients == 2)
        again = ColossusClient(*srv.address)
        msgs = []
        for m in again.messages(max_connects=1):
            msgs.append(m)
            if isinstance(m, Configuration):
                again.stop()
        assert msgs[0] == CFG
        for s in socks:
            s.close()
    assert srv.stats.clients_accepted == 4


def test_clean_stop_from_another_thread_and_restarted_server():
    srv = ColossusServer(CFG, port=0, keepalive_interval_s=0.05).start()
    host, port = srv.address
    client = ColossusClient(host, port, idle_timeout_s=1.0, backoff_initial_s=0.05,
                            backoff_max_s=0.1)
    out = []
    th = consume(client, out)
    assert wait_for(lambda: srv.n_clients == 1)
    srv.stop()  # the radar goes away
    assert wait_for(lambda: client.stats.connect_failures >= 2)
    srv2 = ColossusServer(CFG, port=port, keepalive_interval_s=0.05).start()  # and comes back
    try:
        assert wait_for(lambda: srv2.n_clients == 1)
        time.sleep(0.1)
        serve_rows(srv2, rows(3), t0_unix_s=T0, rate=40.0)
        assert wait_for(lambda: len(out) >= 3)
        client.stop()
        th.join(2)
        assert not th.is_alive()
        assert wait_for(lambda: srv2.n_clients == 0, 2.0)
    finally:
        srv2.stop()
    assert client.stats.connects == 2


def test_short_load_several_clients_full_rate():
    """3 clients, 1600 azimuth messages/s (a CTS350-X's rate) of 400 bins, for 2 s."""
    az, bins = 400, 400
    cfg = Configuration(az, 1752, bins, 5600, 4000, 1600, 1.0, 0.0)
    with ColossusServer(cfg, port=0, keepalive_interval_s=0.5) as srv:
        clients = [ColossusClient(*srv.address, idle_timeout_s=3.0) for _ in range(3)]
        outs = [[] for _ in clients]
        ths = [consume(c, o, max_revolutions=6, max_connects=1) for c, o in zip(clients, outs)]
        assert wait_for(lambda: srv.n_clients == 3)
        time.sleep(0.2)
        payload = np.arange(bins, dtype=np.uint8)

        def rows_full():
            for i in range(8 * az):  # 8 revolutions at 4 Hz = 2 s
                yield i / 1600.0, (i % az) * 2 * np.pi / az, payload

        serve_rows(srv, rows_full(), t0_unix_s=T0, rate=1.0)
        for th in ths:
            th.join(5)
    assert srv.stats.frames_dropped == 0
    for c, o in zip(clients, outs):
        assert len(o) == 6 and all(len(r) == az and r.lost_packets == 0 for r in o)
        assert c.stats.parser.dropped == 0


def test_configuration_change_mid_stream_resets_the_revolution():
    cfg2 = Configuration(AZ, 10000, BINS * 2, ENC, 1000, AZ, 1.0, 3.0)
    with ColossusServer(CFG, port=0, keepalive_interval_s=0.1) as srv:
        client = ColossusClient(*srv.address, idle_timeout_s=2.0)
        out = []
        th = consume(client, out, max_revolutions=3, max_connects=1)
        assert wait_for(lambda: srv.n_clients == 1)
        time.sleep(0.1)
        serve_rows(srv, list(rows(1)) + list(rows(2, 1.0))[: AZ // 2], t0_unix_s=T0, rate=None)
        srv.set_configuration(cfg2)  # the radar changes its geometry half-way round
        wide = [(t, a, np.zeros(BINS * 2, np.float32)) for t, a, _ in rows(2, 3.0)]
        serve_rows(srv, wide, t0_unix_s=T0, rate=None)
        th.join(5)
    assert [r.bins.shape[1] for r in out] == [BINS, BINS * 2, BINS * 2]
    assert client.stats.assembler.discarded_azimuths == AZ // 2
    assert client.stats.parser.configuration_changes == 1

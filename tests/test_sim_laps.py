"""The ``laps`` key of a scenario's ``[trajectory]``: a closed loop driven N times is one
continuous drive N times as long (how an hour-long live stream is simulated: the park loop
× 11); an open path or a lap count out of range is refused with the key named."""

from __future__ import annotations

import re
from pathlib import Path

import k2pi
import pytest

pytestmark = pytest.mark.skipif(not hasattr(k2pi, "Simulator"), reason="needs the simulator")

PARK = Path(__file__).resolve().parent.parent / "crates" / "k2pi-core" / "scenarios" / "park.toml"


def with_laps(tmp_path, laps, closed=True):
    text = re.sub(r"(?m)^laps\s*=\s*\d+\s*$", f"laps = {laps}", PARK.read_text())
    if not closed:
        text = text.replace("closed = true\nlaps", "closed = false\nlaps")
    p = tmp_path / f"park_{laps}_{closed}.toml"
    p.write_text(text)
    return str(p)


def test_the_park_loop_driven_eleven_times_lasts_an_hour(tmp_path):
    one = k2pi.Simulator("park", seed=0)
    eleven = k2pi.Simulator(with_laps(tmp_path, 11), seed=0)
    assert eleven.duration_s == pytest.approx(11 * one.duration_s, rel=1e-12)
    assert eleven.duration_s > 3600.0
    # The default (laps = 1) is the built-in park exactly.
    same = k2pi.Simulator(with_laps(tmp_path, 1), seed=0)
    assert same.duration_s == one.duration_s
    a, b = one.next_revolution(), same.next_revolution()
    assert (a.beats == b.beats).all() and (a.true_pose == b.true_pose).all()


@pytest.mark.parametrize("laps, closed, why", [
    (2, False, "needs closed = true"),
    (0, True, "trajectory.laps"),
    (1001, True, "trajectory.laps"),
])
def test_bad_lap_counts_are_refused(tmp_path, laps, closed, why):
    with pytest.raises(ValueError, match=why):
        k2pi.Simulator(with_laps(tmp_path, laps, closed), seed=0)

"""TUM and KITTI trajectory files: round trips, an independent rotation reference, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import k2pi
from k2pi.trajectory_io import (
    TRAJECTORY_DTYPE,
    TrajectoryWriter,
    read_kitti,
    read_tum,
    write_kitti,
    write_tum,
)


def trajectory(n: int = 200, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.empty(n, dtype=TRAJECTORY_DTYPE)
    out["t_s"] = np.cumsum(rng.uniform(0.005, 0.02, n))
    out["x_m"] = rng.uniform(-300, 300, n)
    out["y_m"] = rng.uniform(-300, 300, n)
    out["yaw_rad"] = rng.uniform(-np.pi, np.pi, n)
    out["yaw_rad"][:3] = [np.pi - 1e-7, -np.pi + 1e-7, 0.0]  # near the wrap
    return out


def yaw_close(a, b, tol):
    d = (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(d).max() < tol


def test_tum_round_trip(tmp_path):
    traj = trajectory()
    p = tmp_path / "t.tum"
    write_tum(p, traj, comment="unit test\nseed 1")
    got = read_tum(p)
    assert got.dtype == TRAJECTORY_DTYPE and len(got) == len(traj)
    np.testing.assert_allclose(got["t_s"], traj["t_s"], atol=1e-9)
    np.testing.assert_allclose(got["x_m"], traj["x_m"], atol=1e-6)
    np.testing.assert_allclose(got["y_m"], traj["y_m"], atol=1e-6)
    yaw_close(got["yaw_rad"], traj["yaw_rad"], 1e-8)
    text = p.read_text().splitlines()
    assert text[0].startswith("#") and text[1] == "# unit test"


def test_tum_lines_match_an_independent_rotation_library(tmp_path):
    traj = trajectory(20)
    p = tmp_path / "t.tum"
    write_tum(p, traj)
    rows = np.loadtxt(p)  # what any TUM tool (evo, ...) does
    assert rows.shape == (20, 8)
    np.testing.assert_allclose(rows[:, 3], 0.0)
    expected = Rotation.from_euler("z", traj["yaw_rad"][:, None]).as_quat()  # scipy: x, y, z, w
    sign = np.sign(expected[:, 3])[:, None]
    np.testing.assert_allclose(rows[:, 4:8], expected * sign, atol=2e-9)


def test_tum_reader_takes_yaw_from_a_tilted_unnormalised_quaternion(tmp_path):
    rng = np.random.default_rng(5)
    euler = np.column_stack([rng.uniform(-3, 3, 50), rng.uniform(-0.1, 0.1, (50, 2))])
    q = Rotation.from_euler("ZYX", euler).as_quat() * 3.0  # not unit: the reader normalises
    p = tmp_path / "tilted.tum"
    with open(p, "w") as f:
        for i, qq in enumerate(q):
            f.write(f"{i * 0.1} {i} {-i} 0.5 {qq[0]:.17g} {qq[1]:.17g} {qq[2]:.17g} {qq[3]:.17g}\n")
    got = read_tum(p)
    yaw_close(got["yaw_rad"], euler[:, 0], 1e-12)
    np.testing.assert_array_equal(got["x_m"], np.arange(50.0))


def test_kitti_round_trip_with_times(tmp_path):
    traj = trajectory()
    p, t = tmp_path / "poses.txt", tmp_path / "times.txt"
    write_kitti(p, traj, times_path=t)
    rows = np.loadtxt(p)
    assert rows.shape == (len(traj), 12)
    r = rows.reshape(-1, 3, 4)[:, :, :3]
    np.testing.assert_allclose(r, Rotation.from_euler("z", traj["yaw_rad"][:, None]).as_matrix(),
                               atol=1e-9)
    got = read_kitti(p, times_path=t)
    np.testing.assert_allclose(got["t_s"], traj["t_s"], atol=1e-9)
    np.testing.assert_allclose(got["x_m"], traj["x_m"], rtol=1e-9)
    yaw_close(got["yaw_rad"], traj["yaw_rad"], 1e-8)
    assert np.isnan(read_kitti(p)["t_s"]).all()  # no times: said so, not invented


def test_streamed_writer_puts_rows_on_disk_as_it_goes(tmp_path):
    traj = trajectory(30)
    p = tmp_path / "live.tum"
    with TrajectoryWriter(p) as w:
        w.write(traj[:10])
        assert len(read_tum(p)) == 10
        plain = np.column_stack([traj[f] for f in TRAJECTORY_DTYPE.names])
        w.write(plain[10:])  # a float (n, 4) array is accepted too
    np.testing.assert_allclose(read_tum(p)["x_m"], traj["x_m"], atol=1e-6)
    assert w.rows_written == 30


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("0 1 2 3 0 0 0\n", "bad.tum:1: expected 8 numbers"),
        ("# c\n0 1 2 3 0 0 0 1\n0 1 2 x 0 0 0 1\n", "bad.tum:3: not a number"),
        ("0 1 2 3 0 0 0 0\n", "bad.tum:1: zero quaternion"),
        ("0 1 nan 3 0 0 0 1\n", "bad.tum:1: non-finite"),
    ],
)
def test_bad_tum_files_name_file_and_line(tmp_path, text, needle):
    p = tmp_path / "bad.tum"
    p.write_text(text)
    with pytest.raises(k2pi.InvalidInputError, match=needle):
        read_tum(p)


def test_bad_kitti_files_are_refused(tmp_path):
    p = tmp_path / "cam.txt"
    # A KITTI camera-frame pose (y down, z forward): rotation about y, not z.
    r = Rotation.from_euler("y", 0.7).as_matrix()
    np.savetxt(p, np.column_stack([r, [1, 2, 3]]).reshape(1, 12))
    with pytest.raises(k2pi.InvalidInputError, match="cam.txt:1: rotation is not about z"):
        read_kitti(p)
    p.write_text("2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(k2pi.InvalidInputError, match="not a rotation matrix"):
        read_kitti(p)
    write_kitti(p, trajectory(3))
    t = tmp_path / "times.txt"
    t.write_text("0\n1\n")
    with pytest.raises(k2pi.InvalidInputError, match="2 times for the 3 poses"):
        read_kitti(p, times_path=t)


def test_bad_trajectories_are_refused_by_name(tmp_path):
    with pytest.raises(k2pi.InvalidInputError, match=r"lacks the fields \['yaw_rad'\]"):
        write_tum(tmp_path / "a.tum", np.zeros(3, dtype=[("t_s", "f8"), ("x_m", "f8"),
                                                           ("y_m", "f8")]))
    with pytest.raises(k2pi.InvalidInputError, match=r"float \(n, 4\)"):
        write_tum(tmp_path / "a.tum", np.zeros((3, 3)))
    bad = trajectory(5)
    bad["y_m"][3] = np.inf
    with pytest.raises(k2pi.InvalidInputError, match="y_m is not finite at row 3"):
        write_kitti(tmp_path / "a.txt", bad)
    with pytest.raises(k2pi.InvalidInputError, match="format"):
        TrajectoryWriter(tmp_path / "a.txt", "csv")
    with pytest.raises(k2pi.InvalidInputError, match="cannot read"):
        read_tum(tmp_path / "missing.tum")

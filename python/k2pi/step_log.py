"""The per-revolution record of a Scan-SLAM run, streamed to disk: one JSON line per
:class:`k2pi.pipeline.StepResult` (``steps.jsonl``), so that a long run keeps no growing list
in memory and a run stopped at any point (Ctrl-C, SIGKILL, a crash) leaves every revolution
it computed readable.

Format (one object per line, in processing order, UTF-8, ``\\n``-terminated, written and
flushed to the OS as each revolution completes)::

    {"revolution": 12, "t_s": 6.25, "pose": [x_m, y_m, yaw_rad],
     "covariance": [[...], [...], [...]], "dead_reckoning": [x_m, y_m, yaw_rad],
     "true_pose": [x_m, y_m, yaw_rad] | null, "matches": [{...}, ...],
     "new_frame": 3 | null, "skipped": "why" | null,
     "anchor": 5 | null, "relative": [x_m, y_m, yaw_rad] | null,
     "relative_covariance": [[...], [...], [...]] | null,
     "gauge_relative": [x_m, y_m, yaw_rad] | null, "gauge_covariance": [[...], ...] | null}

``anchor`` / ``relative`` / ``relative_covariance``: the newest landmark frame's index at that
step and the pose relative to it (``frame_from_vehicle``) with its covariance — what the
frame-smoothed trajectory is made of. Logs written before these fields existed read back with
them None: those poses are unanchored (the smoothed trajectory keeps the filter's pose).
``gauge_relative`` / ``gauge_covariance``: the same relative to the gauge of the gauge-fixed NEES,
the vehicle's pose at the revolution that made landmark frame 0 (``ScanSlam.gauge_index``; logs
written before session 11 hold it relative to frame 0 itself); None before frame 0 and in older logs.

Floats are written with Python's shortest round-trip repr, so reading a line back gives the
bit-identical values (non-finite values appear as ``NaN`` / ``Infinity``, as Python's
``json`` writes them). The ``matches`` objects are the pipeline's match records
(``docs/pipeline.md``). A last line cut short by a kill is ignored by the reader.

- :class:`StepLogWriter`: append results (what ``ScanSlam(step_log=...)`` uses).
- :func:`read_step_log`: the :class:`~k2pi.pipeline.StepResult` objects back, one at a time.
- :func:`step_arrays`: the numeric columns of any sequence of results, or of a log file,
  without keeping the result objects (what the output writers use).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from k2pi.errors import InvalidInputError


def _plain(x: Any) -> Any:
    """json ``default``: numpy scalars and arrays as Python numbers and lists."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def _vec(x: Any) -> Any:
    return None if x is None else np.asarray(x, dtype=np.float64).tolist()


def encode_result(r: Any) -> str:
    """One :class:`~k2pi.pipeline.StepResult` as a JSON line (with its ``\\n``)."""
    d = {
        "revolution": int(r.revolution),
        "t_s": float(r.t_s),
        "pose": np.asarray(r.pose, dtype=np.float64).tolist(),
        "covariance": np.asarray(r.covariance, dtype=np.float64).tolist(),
        "dead_reckoning": np.asarray(r.dead_reckoning, dtype=np.float64).tolist(),
        "true_pose": None if r.true_pose is None else np.asarray(r.true_pose, dtype=np.float64).tolist(),
        "matches": r.matches,
        "new_frame": None if r.new_frame is None else int(r.new_frame),
        "skipped": r.skipped,
        "anchor": None if getattr(r, "anchor", None) is None else int(r.anchor),
        "relative": _vec(getattr(r, "relative", None)),
        "relative_covariance": _vec(getattr(r, "relative_covariance", None)),
        "gauge_relative": _vec(getattr(r, "gauge_relative", None)),
        "gauge_covariance": _vec(getattr(r, "gauge_covariance", None)),
    }
    return json.dumps(d, separators=(",", ":"), default=_plain) + "\n"


def decode_result(line: str) -> Any:
    """The :class:`~k2pi.pipeline.StepResult` of one JSON line."""
    from k2pi.pipeline import StepResult

    d = json.loads(line)
    tp = d["true_pose"]
    return StepResult(
        revolution=int(d["revolution"]),
        t_s=float(d["t_s"]),
        pose=np.array(d["pose"], dtype=np.float64),
        covariance=np.array(d["covariance"], dtype=np.float64),
        dead_reckoning=np.array(d["dead_reckoning"], dtype=np.float64),
        true_pose=None if tp is None else np.array(tp, dtype=np.float64),
        matches=d["matches"],
        new_frame=d["new_frame"],
        skipped=d["skipped"],
        anchor=None if d.get("anchor") is None else int(d["anchor"]),
        relative=None if d.get("relative") is None else np.array(d["relative"], dtype=np.float64),
        relative_covariance=None if d.get("relative_covariance") is None else np.array(d["relative_covariance"], dtype=np.float64),
        gauge_relative=None if d.get("gauge_relative") is None else np.array(d["gauge_relative"], dtype=np.float64),
        gauge_covariance=None if d.get("gauge_covariance") is None else np.array(d["gauge_covariance"], dtype=np.float64),
    )


class StepLogWriter:
    """Appends :class:`~k2pi.pipeline.StepResult` lines to ``path`` (created, or truncated),
    each flushed to the OS at once: another process, or this one after a kill, reads every
    result written so far."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.count = 0
        try:
            self._f: IO[str] | None = open(self.path, "w", encoding="utf-8")  # noqa: SIM115
        except OSError as exc:
            raise InvalidInputError(f"cannot write the step log {self.path}: {exc}") from exc

    def write(self, result: Any) -> None:
        if self._f is None:
            raise InvalidInputError(f"the step log {self.path} is closed")
        self._f.write(encode_result(result))
        self._f.flush()
        self.count += 1

    @property
    def closed(self) -> bool:
        return self._f is None

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __del__(self) -> None:
        # Every line is flushed already; an owner dropped without close() loses nothing.
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from a finaliser
            pass

    def __enter__(self) -> StepLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _lines(path: str | os.PathLike[str]) -> Iterator[str]:
    """Complete lines of a step log; a last line without its ``\\n`` (cut by a kill) is
    dropped, a malformed complete line is an error naming it."""
    p = Path(path)
    try:
        fh = open(p, encoding="utf-8")  # noqa: SIM115
    except OSError as exc:
        raise InvalidInputError(f"cannot read the step log {p}: {exc}") from exc
    with fh:
        for line in fh:
            if not line.endswith("\n"):
                return
            if line.strip():
                yield line


def read_step_log(path: str | os.PathLike[str]) -> Iterator[Any]:
    """The :class:`~k2pi.pipeline.StepResult` objects of a step log, in order (a generator:
    one result in memory at a time)."""
    for n, line in enumerate(_lines(path), 1):
        try:
            yield decode_result(line)
        except (ValueError, KeyError, TypeError) as exc:
            raise InvalidInputError(f"{path}: line {n} is not a step record: {exc}") from exc


@dataclass
class StepArrays:
    """The numeric columns of a run's results, one row per revolution, in order."""

    revolution: np.ndarray       # int64 (n,)
    t_s: np.ndarray              # float64 (n,)
    pose: np.ndarray             # float64 (n, 3) the estimate
    covariance: np.ndarray       # float64 (n, 3, 3)
    dead_reckoning: np.ndarray   # float64 (n, 3)
    true_pose: np.ndarray        # float64 (n, 3), NaN where unknown
    has_truth: np.ndarray        # bool (n,)
    accepted: np.ndarray         # bool (n,): at least one match accepted
    new_frame: np.ndarray        # int64 (n,), -1 where none
    anchor: np.ndarray           # int64 (n,): newest landmark frame at that step, -1 where none
    relative: np.ndarray         # float64 (n, 3): frame_from_vehicle, NaN where unanchored
    relative_covariance: np.ndarray  # float64 (n, 3, 3), NaN where unanchored
    gauge_relative: np.ndarray   # float64 (n, 3): gauge_from_vehicle, NaN before frame 0 (or old logs)
    gauge_covariance: np.ndarray  # float64 (n, 3, 3), NaN where gauge_relative is

    def __len__(self) -> int:
        return int(self.t_s.size)


def step_arrays(results: Iterable[Any] | str | os.PathLike[str]) -> StepArrays:
    """:class:`StepArrays` of results (any iterable of ``StepResult``) or of a step log file
    (read line by line: the result objects are not kept)."""
    src = read_step_log(results) if isinstance(results, (str, os.PathLike)) else results
    rev: list[int] = []
    t: list[float] = []
    pose: list[Any] = []
    cov: list[Any] = []
    dr: list[Any] = []
    tp: list[Any] = []
    has: list[bool] = []
    acc: list[bool] = []
    nf: list[int] = []
    anc: list[int] = []
    rel: list[Any] = []
    rcov: list[Any] = []
    grel: list[Any] = []
    gcov: list[Any] = []
    nan3 = np.full(3, np.nan)
    nan33 = np.full((3, 3), np.nan)
    for r in src:
        rev.append(int(r.revolution))
        t.append(float(r.t_s))
        pose.append(np.asarray(r.pose, dtype=np.float64))
        cov.append(np.asarray(r.covariance, dtype=np.float64))
        dr.append(np.asarray(r.dead_reckoning, dtype=np.float64))
        has.append(r.true_pose is not None)
        tp.append(nan3 if r.true_pose is None else np.asarray(r.true_pose, dtype=np.float64))
        acc.append(any(m.get("accepted", False) for m in r.matches))
        nf.append(-1 if r.new_frame is None else int(r.new_frame))
        a = getattr(r, "anchor", None)
        z = getattr(r, "relative", None)
        anchored = a is not None and z is not None
        anc.append(int(a) if anchored else -1)
        rel.append(np.asarray(z, dtype=np.float64) if anchored else nan3)
        zc = getattr(r, "relative_covariance", None)
        rcov.append(np.asarray(zc, dtype=np.float64) if anchored and zc is not None else nan33)
        gz, gc = getattr(r, "gauge_relative", None), getattr(r, "gauge_covariance", None)
        gauged = gz is not None and gc is not None
        grel.append(np.asarray(gz, dtype=np.float64) if gauged else nan3)
        gcov.append(np.asarray(gc, dtype=np.float64) if gauged else nan33)
    n = len(t)
    return StepArrays(
        revolution=np.array(rev, dtype=np.int64),
        t_s=np.array(t, dtype=np.float64),
        pose=np.array(pose, dtype=np.float64).reshape(n, 3),
        covariance=np.array(cov, dtype=np.float64).reshape(n, 3, 3),
        dead_reckoning=np.array(dr, dtype=np.float64).reshape(n, 3),
        true_pose=np.array(tp, dtype=np.float64).reshape(n, 3),
        has_truth=np.array(has, dtype=bool),
        accepted=np.array(acc, dtype=bool),
        new_frame=np.array(nf, dtype=np.int64),
        anchor=np.array(anc, dtype=np.int64),
        relative=np.array(rel, dtype=np.float64).reshape(n, 3),
        relative_covariance=np.array(rcov, dtype=np.float64).reshape(n, 3, 3),
        gauge_relative=np.array(grel, dtype=np.float64).reshape(n, 3),
        gauge_covariance=np.array(gcov, dtype=np.float64).reshape(n, 3, 3),
    )


__all__ = ["StepArrays", "StepLogWriter", "decode_result", "encode_result", "read_step_log", "step_arrays"]

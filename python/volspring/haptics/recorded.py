"""A device that replays a recorded trajectory through a :class:`~.client.Client`.

    path = press_cycle(top=(0, 0, 0.05), depth=0.004, tip_radius=0.008, period=2.0)
    rec = RecordedDevice(path).run(client)       # paced at the rows' times
    rec.latency_s, rec.force, rec.work_J()

The trajectory is rows of (t s, x m, y m, z m), from an array, a ``.npy``
file or a CSV file (a header line is skipped). Each row is sent when its
time comes and the reply waited for, as a servo loop that blocks on the
exchange would; what came back is kept for the tests and for latency.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence, Union

import numpy as np

from .client import BridgeError, Client, HapticsTimeout

__all__ = ["RecordedDevice", "Recording", "press_cycle", "load_trajectory"]


def load_trajectory(source: Union[str, Path, np.ndarray]) -> np.ndarray:
    """(n,4) float64 rows (t s, x, y, z m), times increasing."""
    if isinstance(source, (str, Path)):
        p = Path(source)
        if p.suffix == ".npy":
            a = np.load(p)
        else:
            a = np.loadtxt(p, delimiter=",", ndmin=2, comments="#",
                           skiprows=1 if not _numeric(p.read_text().split("\n", 1)[0]) else 0)
    else:
        a = np.asarray(source, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 4 or len(a) < 1:
        raise ValueError(f"a trajectory is rows of (t, x, y, z); got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("the trajectory holds non-finite values")
    if (np.diff(a[:, 0]) < 0).any():
        raise ValueError("the trajectory's times (first column, s) must not decrease")
    return a.astype(np.float64)


def _numeric(line: str) -> bool:
    try:
        [float(c) for c in line.split(",") if c.strip()]
        return True
    except ValueError:
        return False


def press_cycle(top: Sequence[float], depth: float, tip_radius: float, period: float = 2.0,
                cycles: int = 1, rate_hz: float = 1000.0, clearance: float = 0.002,
                normal: Sequence[float] = (0.0, 0.0, 1.0), hold: float = 0.0) -> np.ndarray:
    """A press and release along ``-normal`` at the surface point ``top``:
    the sphere's centre starts ``clearance`` (m) clear of the surface, goes
    ``depth`` (m) into it and back, a raised cosine of ``period`` s, with
    ``hold`` s at the deepest point; ``cycles`` times; rows at ``rate_hz``."""
    n = np.asarray(normal, float)
    n /= np.linalg.norm(n)
    start = np.asarray(top, float) + n * (tip_radius + clearance)
    travel = clearance + depth
    one = []
    t = np.arange(0.0, period / 2, 1.0 / rate_hz)
    down = travel * 0.5 * (1 - np.cos(np.pi * t / (period / 2)))
    one.append(down)
    if hold > 0:
        one.append(np.full(int(round(hold * rate_hz)), travel))
    one.append(travel - down)
    s = np.concatenate(one)
    s = np.concatenate([s] * cycles + [np.zeros(1)])
    times = np.arange(len(s)) / rate_hz
    return np.column_stack([times, start[None, :] - s[:, None] * n[None, :]])


class Recording:
    """What a replay sent and got: per row the position sent (m), send and
    receive times (s, the client's monotonic clock), the force (N, NaN when
    the reply was lost), status bits and the bridge's time stamp (ns)."""

    def __init__(self, n: int):
        self.position = np.full((n, 3), np.nan)
        self.sent = np.full(n, np.nan)
        self.received = np.full(n, np.nan)
        self.force = np.full((n, 3), np.nan)
        self.status = np.zeros(n, np.int64)
        self.bridge_time_ns = np.zeros(n, np.int64)
        self.loop_rate_hz = np.zeros(n)
        self.lost = 0
        self.late = 0  # rows sent more than one period after their time

    @property
    def latency_s(self) -> np.ndarray:
        """Device send to force received, s, for the rows that got a reply."""
        d = self.received - self.sent
        return d[np.isfinite(d)]

    def work_J(self) -> float:
        """∮ F·dx over the replay, J: the work of the rendered force on the
        device, each force held from its row to the next (a servo loop's
        zero-order hold). Negative: the tissue took energy from the hand."""
        ok = np.isfinite(self.force).all(axis=1)
        f, x = self.force[ok], self.position[ok]
        return float(np.einsum("ij,ij->", f[:-1], np.diff(x, axis=0)))

    def hold_ambiguity_J(self) -> float:
        """Half the gap between holding each force forward and backward on
        the sampled path, J: Σ ½|ΔF·Δx|. The work of a sampled path is
        known to no better than this (docs/haptics.md, passivity)."""
        ok = np.isfinite(self.force).all(axis=1)
        f, x = self.force[ok], self.position[ok]
        return float(0.5 * np.abs(np.einsum("ij,ij->i", np.diff(f, axis=0), np.diff(x, axis=0))).sum())


class RecordedDevice:
    """Replays ``trajectory`` (see :func:`load_trajectory`) through a client."""

    def __init__(self, trajectory, buttons: int = 0):
        self.trajectory = load_trajectory(trajectory)
        self.buttons = buttons

    def run(self, client: Client, paced: bool = True) -> Recording:
        """Send every row (at its time when ``paced``), wait for each reply."""
        rows = self.trajectory
        rec = Recording(len(rows))
        period = float(np.median(np.diff(rows[:, 0]))) if len(rows) > 1 else 0.0
        t0 = time.perf_counter()
        for k, (t, x, y, z) in enumerate(rows):
            if paced:
                wait = t0 + t - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                elif -wait > period > 0:
                    rec.late += 1
            rec.position[k] = (x, y, z)
            rec.sent[k] = time.perf_counter()
            try:
                r = client.exchange_full((x, y, z), self.buttons)
            except (HapticsTimeout, BridgeError):
                rec.lost += 1
                continue
            rec.received[k] = time.perf_counter()
            rec.force[k] = r.force
            rec.status[k] = r.status
            rec.bridge_time_ns[k] = r.bridge_time_ns
            rec.loop_rate_hz[k] = r.loop_rate_hz
        return rec

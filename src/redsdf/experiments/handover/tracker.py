"""The simulated body tracker: a clip's true landmarks with a depth camera's noise, dropouts, latency and outage."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from redsdf.perception.ik import BodyPoints
from redsdf.perception.keypoints import FORMATS


@dataclass
class TrackerConfig:
    """The simulated body tracker: what a depth camera's skeleton tracking delivers."""

    format: str = "azure-kinect"  # whose keypoints (perception.keypoints.FORMATS)
    rate_hz: float = 30.0  # frames per second (Azure Kinect: 30)
    noise: float = 0.02  # metres, standard deviation per axis of each keypoint
    dropout: float = 0.2  # probability that a keypoint is missing from a frame
    latency_s: float = 0.03  # from capture to the estimate's arrival
    outage: tuple[float, float] | None = (3.2, 3.8)  # seconds with no frames at all (the watchdog's test)

    def __post_init__(self) -> None:
        if self.format not in FORMATS:
            raise ValueError(f"unknown keypoint format '{self.format}'; known: {', '.join(FORMATS)}")
        if self.rate_hz <= 0 or self.noise < 0 or not 0 <= self.dropout < 1 or self.latency_s < 0:
            raise ValueError("need rate_hz > 0, noise >= 0, dropout in [0, 1) and latency_s >= 0")


class SimulatedTracker:
    """A body tracker watching a clip: every 1 / rate_hz (none during the outage) it captures the format's
    landmarks at the clip's true pose, with noise and dropouts, seeded, and delivers the frame ``latency_s``
    later."""

    def __init__(self, config: TrackerConfig, body, clip, seed: int, until_s: float):
        from redsdf.perception.keypoints import landmarks_for

        self.config, self.clip = config, clip
        self.names = FORMATS[config.format]
        self.landmarks = BodyPoints.landmarks(body, landmarks_for(self.names, config.format))
        self.rng = np.random.default_rng([seed, 21])
        times = np.arange(0.0, until_s, 1.0 / config.rate_hz)
        if config.outage is not None:
            times = times[(times < config.outage[0]) | (times >= config.outage[1])]
        self._captures = list(times)
        self._pending: list[tuple[float, tuple[np.ndarray, np.ndarray]]] = []  # (capture time, frame) on the way

    def arrived(self, now_s: float) -> list[tuple[float, tuple[np.ndarray, np.ndarray]]]:
        """The frames delivered by ``now_s``, oldest first: (capture time s, (positions (K, 3) metres with NaN
        where dropped, confidences (K,)))."""
        while self._captures and self._captures[0] <= now_s + 1e-9:
            stamp = self._captures.pop(0)
            frame = self.clip.frame_at(stamp, loop=False)
            self._pending.append((stamp, self.frame(self.clip.q[frame].astype(np.float64),
                                                    self.clip.root[frame].astype(np.float64))))
        due = [p for p in self._pending if p[0] + self.config.latency_s <= now_s + 1e-9]
        self._pending = self._pending[len(due):]
        return due

    def frame(self, q: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (K, 3) metres (NaN where dropped) and confidences (K,) of one frame at pose (q, root)."""
        c = self.config
        positions = self.landmarks.at(q[None], root[None])[0] + self.rng.normal(0.0, c.noise, (len(self.names), 3))
        seen = self.rng.random(len(self.names)) >= c.dropout
        return np.where(seen[:, None], positions, np.nan), seen.astype(np.float64)

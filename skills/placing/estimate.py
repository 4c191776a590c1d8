"""A state estimator for the placing observation: :class:`PoseFilter` (env option ``estimator="kalman"``).

Under the ``cell`` model (:mod:`skills.placing.uncertainty`) every observed
position (TCP, held block, base block) carries white noise of 1 mm, while the
sensed velocities carry only 0.001 m/s.  One reading a step is what the
guarded controller steers on, and its error budget puts the position noise
at a third of its placing error (docs/results.md).  A plain running mean of
the readings lags behind the moving block and made placing worse
(``benchmarks/place_filter_probe.py``).  This filter does not lag: it
predicts each position from the previous estimate and the observed velocity
over the control step, and then blends in the new reading, per axis, with the
gain of a Kalman filter for a random walk
(:meth:`PoseFilter.update`):

- predict ``x = x + v * DT``, with ``v`` the velocity read with the new
  position (in the placing env it is the body's velocity at the end of the
  control step, which over a step of constant commanded joint velocities is
  within 0.02 mm of the step's mean, measured in the exact cell at under
  3 cm/s);
- grow the variance by the process noise: the velocity's sensing noise over a
  step, ``(velocity_std * DT)**2``, plus ``(DT * |v - v_prev|)**2`` for how
  far the motion changed over the step (the carry's accelerations make the
  filter follow the readings, the slow approach makes it average them);
- blend in the reading with gain ``K = P / (P + position_std**2)``.

It is a sensing-side stage, not a controller: with ``estimator="kalman"`` the
placing env (:class:`skills.placing.env.PlaceBlockEnv`) replaces the
observed positions by their estimates, so every controller reads them and a
residual policy's base controller reads what the policy reads.  Its
parameters are the sensors' noise figures, which a calibrated cell states:
the env takes them from the cell's uncertainty model
(:class:`skills.placing.uncertainty.Uncertainty`'s ``obs_pos_noise`` and
``obs_noise``: 1 mm and 0.001 m/s under ``cell``), never from a draw.  With
no position noise (``none``) the filter passes the readings through
unchanged.  Rotations, joint angles, the wrench and the targets pass through
unchanged (the targets are not sensed).

Frames: world = robot base frame, metres, seconds.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from skills.placing.spaces import ObsLayout
from skills.placing.task import DT

FILTERED = (("tcp_pos", "tcp_vel"), ("held_pos", "held_vel"), ("base_pos", "base_vel"))
"""The (position, velocity) entries of the observation the filter estimates."""


class PoseFilter:
    """Per-axis Kalman filter of the observed positions, predicted with the observed velocities.

    ``position_std`` (m) and ``velocity_std`` (m/s): the sensors' white noise
    (:meth:`set_noise`; 0 m: the readings pass through).
    Stateful: :meth:`reset` at an episode's start (the env does); the first
    reading after it is taken as it is.  See the module docstring.
    """

    def __init__(
        self,
        layout: ObsLayout,
        *,
        position_std: float = 0.001,
        velocity_std: float = 0.001,
        entries: Sequence[tuple[str, str]] = FILTERED,
    ) -> None:
        self.layout = layout
        self.set_noise(position_std, velocity_std)
        self._pos = np.concatenate([np.arange(layout.size)[layout[p]] for p, _ in entries])
        self._vel = np.concatenate([np.arange(layout.size)[layout[v]] for _, v in entries])
        self.reset()

    def set_noise(self, position_std: float, velocity_std: float) -> None:
        """The sensors' noise figures (m, m/s); ``position_std`` 0: readings pass through unchanged."""
        if not (position_std >= 0 and velocity_std >= 0):
            raise ValueError("position_std and velocity_std must be >= 0")
        self.position_std = float(position_std)
        self.velocity_std = float(velocity_std)

    def reset(self) -> None:
        """Forget the estimate: the next observation's readings are taken as they are."""
        self._x: np.ndarray | None = None
        self._P = np.zeros(len(self._pos))
        self._v = np.zeros(len(self._pos))

    @property
    def std(self) -> np.ndarray | None:
        """The filter's current standard deviation per estimated entry (m; None before a reading)."""
        return None if self._x is None else np.sqrt(self._P)

    def update(self, obs: np.ndarray) -> np.ndarray:
        """The observation with its filtered positions replaced by their estimates (a copy, same dtype)."""
        o = np.asarray(obs)
        z = o[self._pos].astype(float)
        v = o[self._vel].astype(float)
        R = self.position_std**2
        if R == 0.0:
            return np.array(o, copy=True)  # exact readings: nothing to filter
        if self._x is None:
            self._x, self._P = z, np.full(len(z), R)
        else:
            dv = v - self._v
            x = self._x + v * DT
            P = self._P + (self.velocity_std * DT) ** 2 + (dv * DT) ** 2
            K = P / (P + R)
            self._x = x + K * (z - x)
            self._P = (1.0 - K) * P
        self._v = v
        out: np.ndarray = o.copy()
        out[self._pos] = self._x
        return out

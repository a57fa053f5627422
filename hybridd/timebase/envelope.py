"""A line through the lower envelope of (device time, host arrival) pairs.

Arrival delays are one-sided: a record can arrive late, never early. A least
squares line through the arrivals is biased by the mean delay (half the
16 ms latency timer behind an FTDI adapter), and its slope by any pattern in
the delays. Here the window (a few seconds) is cut into bins; the earliest
arrival of each bin is a point on the envelope; the slope is the least
squares line through those points and the offset sits at a low percentile
of all residuals. The slope follows crystal drift (tens of ppm).

Written by hand: this is a few lines of numpy over a ring buffer; a Kalman
filter (filterpy's `KalmanFilter` would fit the state) tracks the mean,
which is exactly the bias this avoids.
"""

from __future__ import annotations

import numpy as np

WINDOW = 256
REFIT_EVERY = 16
OFFSET_PERCENTILE = 0.5
BINS = 8


class EnvelopeFit:
    """Host time (ns) as a function of a device time axis (any unit), from arrivals."""

    def __init__(self, nominal_ns_per_unit: float, window: int = WINDOW) -> None:
        self.nominal = float(nominal_ns_per_unit)
        self._dev = np.zeros(window)
        self._host = np.zeros(window)
        self._n = 0
        self._i = 0
        self._window = window
        self._origin_dev = 0.0
        self._origin_host = 0
        self.slope = self.nominal  # host ns per device unit
        self.offset_ns = 0.0  # host - origin_host at device origin, on the envelope
        self._since_fit = 0
        # a refit sorts the window: for long windows, now and then is enough (the slope
        # moves with the crystal's temperature, over minutes)
        self._refit_every = max(REFIT_EVERY, window // 16)

    @property
    def ready(self) -> bool:
        return self._n > 0

    def reset(self) -> None:
        self._n = 0
        self._i = 0
        self.slope = self.nominal
        self._since_fit = 0

    def add(self, device_t: float, host_ns: int) -> None:
        """One arrival: the device's time for it and when it reached the host."""
        if self._n == 0:
            self._origin_dev, self._origin_host = float(device_t), int(host_ns)
            self.offset_ns = 0.0
        self._dev[self._i] = device_t - self._origin_dev
        self._host[self._i] = host_ns - self._origin_host
        self._i = (self._i + 1) % self._window
        self._n = min(self._n + 1, self._window)
        self._since_fit += 1
        if self._n <= 8 or self._since_fit >= self._refit_every:
            self._fit()
        else:  # between refits, a new earliest arrival pulls the line down at once
            resid = (host_ns - self._origin_host) - self.slope * (device_t - self._origin_dev)
            self.offset_ns = min(self.offset_ns, resid)

    def _fit(self) -> None:
        self._since_fit = 0
        d = self._dev[: self._n]
        h = self._host[: self._n]
        span = d.max() - d.min() if self._n > 1 else 0.0
        if self._n >= 4 * BINS and span > 0:
            order = np.argsort(d)
            bins = np.array_split(order, BINS)
            resid = h - self.nominal * d
            low = np.array([b[np.argmin(resid[b])] for b in bins])
            dl, hl = d[low], h[low]
            dm, hm = dl.mean(), hl.mean()
            denom = np.dot(dl - dm, dl - dm)
            if denom > 0:
                slope = float(np.dot(dl - dm, hl - hm) / denom)
                # a crystal is within a few hundred ppm of nominal: anything else is a jump
                if abs(slope / self.nominal - 1.0) < 1e-3:
                    self.slope = slope
        resid = h - self.slope * d
        self.offset_ns = (
            float(np.percentile(resid, OFFSET_PERCENTILE)) if self._n >= 32 else float(resid.min())
        )

    def host_ns(self, device_t: float) -> int:
        """The host time at which the device's clock read `device_t`, on the envelope."""
        return self._origin_host + round(
            self.offset_ns + self.slope * (device_t - self._origin_dev)
        )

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

Cost. A refit runs every 16 arrivals or more, so it dominates the clock
mapping. Device times normally only grow (a cycle counter, a slot number),
and then the ring buffer read from its oldest entry is already sorted: the
bins are contiguous runs and need neither `argsort` nor `array_split`, and the
offset's percentile needs only two order statistics (`np.partition`), with
numpy's own linear interpolation written out (`_low_percentile`). When the
window holds a device time that did not grow, the fit sorts as before. Both
ways give the same line, bit for bit, as the general sort-and-percentile fit
(`tests/test_timebase.py` checks against a copy of it).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

WINDOW = 256
REFIT_EVERY = 16
OFFSET_PERCENTILE = 0.5
BINS = 8


def _low_percentile(values: np.ndarray, percentile: float) -> float:
    """`np.percentile(values, percentile)` (method "linear"), for finite values.

    The same arithmetic as numpy's: the virtual index `(n - 1) * q`, its two
    neighbouring order statistics, and the interpolation from the nearer one.
    Only those two are selected (`np.partition`), without percentile's
    general machinery, which costs ten times the selection on a short window.
    """
    n = len(values)
    virtual = (n - 1) * (percentile / 100)
    k = math.floor(virtual)
    if k >= n - 1:
        return float(values.max())
    gamma = virtual - k
    lo, hi = np.partition(values, (k, k + 1))[k : k + 2].tolist()
    diff = hi - lo
    return hi - diff * (1 - gamma) if gamma >= 0.5 else lo + diff * gamma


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
        self._last_dev = 0.0  # device time of the newest arrival, from the origin
        self._rising = 0  # how many of the newest arrivals have strictly rising device times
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
            self._rising = 0
        dev = device_t - self._origin_dev
        host = host_ns - self._origin_host
        self._rising = self._rising + 1 if (self._rising == 0 or dev > self._last_dev) else 1
        self._last_dev = dev
        self._dev[self._i] = dev
        self._host[self._i] = host
        self._i = (self._i + 1) % self._window
        self._n = min(self._n + 1, self._window)
        self._since_fit += 1
        if self._n <= 8 or self._since_fit >= self._refit_every:
            self._fit()
        else:  # between refits, a new earliest arrival pulls the line down at once
            self.offset_ns = min(self.offset_ns, host - self.slope * dev)

    def _fit(self) -> None:
        self._since_fit = 0
        if self._rising >= self._n:
            d, h = self._oldest_first(self._dev), self._oldest_first(self._host)
            if self._n >= 4 * BINS:
                self._fit_slope(d, h, None)
        else:
            d, h = self._dev[: self._n], self._host[: self._n]
            span = d.max() - d.min() if self._n > 1 else 0.0
            if self._n >= 4 * BINS and span > 0:
                self._fit_slope(d, h, np.argsort(d))
        resid = h - self.slope * d
        self.offset_ns = (
            _low_percentile(resid, OFFSET_PERCENTILE) if self._n >= 32 else float(resid.min())
        )

    def _oldest_first(self, ring: np.ndarray) -> np.ndarray:
        """The window's entries of `ring` in arrival order."""
        if self._n < self._window or self._i == 0:
            return ring[: self._n]
        return np.concatenate((ring[self._i :], ring[: self._i]))

    def _fit_slope(self, d: np.ndarray, h: np.ndarray, order: np.ndarray | None) -> None:
        """The slope through the earliest arrival of each bin of device time.

        `order` sorts `d`; None when `d` is sorted already (strictly rising),
        where the bins, `np.array_split`'s cut of the sorted window, are
        contiguous.
        """
        n = len(d)
        resid = h - self.nominal * d
        if order is not None:
            bins = np.array_split(order, BINS)
            low = np.array([b[np.argmin(resid[b])] for b in bins])
        elif n % BINS == 0:
            low = resid.reshape(BINS, -1).argmin(axis=1) + np.arange(0, n, n // BINS)
        else:
            size, extra = divmod(n, BINS)  # array_split: the first `extra` bins one longer
            starts = [k * size + min(k, extra) for k in range(BINS + 1)]
            low = np.array([a + np.argmin(resid[a:b]) for a, b in itertools.pairwise(starts)])
        dl, hl = d[low], h[low]
        dm, hm = dl.mean(), hl.mean()
        denom = np.dot(dl - dm, dl - dm)
        if denom > 0:
            slope = float(np.dot(dl - dm, hl - hm) / denom)
            # a crystal is within a few hundred ppm of nominal: anything else is a jump
            if abs(slope / self.nominal - 1.0) < 1e-3:
                self.slope = slope

    def host_ns(self, device_t: float) -> int:
        """The host time at which the device's clock read `device_t`, on the envelope."""
        return self._origin_host + round(
            self.offset_ns + self.slope * (device_t - self._origin_dev)
        )

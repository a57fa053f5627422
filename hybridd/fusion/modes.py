"""Which estimator an object gets: the main one or a baseline, by name.

`make_estimator(mode, name, config)` is the factory hook: `"hybridd"` is the
main `ObjectEstimator`, `"paper"` the seed paper's scheme
(`hybridd.fusion.paper`), `"hold"` the hold-the-last-fix baseline
(`hybridd.fusion.hold`). All three share the interface the `Tracker` uses,
`observe(obs) -> list[PoseEstimate]`.

The daemon's `[estimator] mode` and the benchmarks' side-by-side runs both
pick estimators here; `ModeTracker` is a `Tracker` built with this factory.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from hybridd.fusion.estimator import EstimatorConfig, ObjectEstimator
from hybridd.fusion.hold import HoldEstimator
from hybridd.fusion.paper import PaperEstimator
from hybridd.fusion.tracker import Estimator, EstimatorFactory, LaserSpec, ObjectSpec, Tracker

Mode = Literal["hybridd", "paper", "hold"]


ESTIMATORS: dict[str, EstimatorFactory] = {
    "hybridd": ObjectEstimator,
    "paper": PaperEstimator,
    "hold": HoldEstimator,
}


def make_estimator(
    mode: str, name: str, config: EstimatorConfig, options: object | None = None
) -> Estimator:
    """The estimator of `mode` for object `name`; `options` go to a baseline's constructor
    (`PaperOptions`, `HoldOptions`)."""
    try:
        factory = ESTIMATORS[mode]
    except KeyError:
        known = sorted(ESTIMATORS)
        raise ValueError(f"unknown estimator mode {mode!r}; choose one of {known}") from None
    if options is None:
        return factory(name, config)
    return factory(name, config, options)  # type: ignore[call-arg]


class ModeTracker(Tracker):
    """A `Tracker` whose objects all use the estimator of one mode."""

    def __init__(
        self,
        lasers: Sequence[LaserSpec],
        objects: Sequence[ObjectSpec],
        mode: str = "hybridd",
        options: object | None = None,
    ) -> None:
        super().__init__(
            lasers, objects, estimator_factory=lambda n, c: make_estimator(mode, n, c, options)
        )
        self.mode = mode

"""Evaluation against ground truth: replays of emulated sessions, errors, consistency.

- `replay`: an emulated session's bytes through the real decoders into a tracker;
- `modes`: the estimator factory (`make_estimator`: "hybridd", "paper", "hold")
  and `ModeTracker` (from `hybridd.fusion.modes`);
- `truth`: the scenario behind a session, its clock, which body is which;
- `oracle`: eq. (6) with the true X and noise-free readings (and the
  true-transmitter reference for components);
- `metrics`: errors at each pose's time stamp, phases, RMS / p95,
  end-of-outage windows, NEES;
- `flags`: the accuracy flag's timing against the true error;
- `accuracy`: one seed of `bench/accuracy.py`, every mode, gathered across seeds.
"""

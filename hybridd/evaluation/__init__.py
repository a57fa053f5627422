"""Evaluation against ground truth: replays of emulated sessions, errors, consistency."""

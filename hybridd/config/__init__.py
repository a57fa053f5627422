"""The configuration file: models, loading, checks, and its translation to the tracker's specs."""

from hybridd.config.load import Loaded, load_config, parse_config
from hybridd.config.model import HybriddConfig
from hybridd.config.problems import ConfigError, Problem
from hybridd.config.specs import Plan, PortPlan, plan

__all__ = [
    "ConfigError",
    "HybriddConfig",
    "Loaded",
    "Plan",
    "PortPlan",
    "Problem",
    "load_config",
    "parse_config",
    "plan",
]

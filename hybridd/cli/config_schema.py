"""`hybridd config-schema`: the configuration file's JSON schema, for editors and validators."""

from __future__ import annotations

import argparse
import json

from hybridd.config.model import HybriddConfig


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config-schema", help="print the configuration's JSON schema")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    schema = HybriddConfig.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "hybridd configuration (TOML)"
    print(json.dumps(schema, indent=2))
    return 0

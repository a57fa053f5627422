"""The [zenoh] table to a Zenoh configuration: the transmission queue size."""

from __future__ import annotations

import json
from pathlib import Path

import pydantic
import pytest

from hybridd.config.model import Zenoh
from hybridd.output.zenoh_config import zenoh_config

QUEUE = "transport/link/tx/queue/size/data"


def test_the_tx_queue_is_zenohs_unless_set():
    assert json.loads(zenoh_config(Zenoh(), Path(".")).get_json(QUEUE)) == 2
    assert json.loads(zenoh_config(Zenoh(tx_queue_size=16), Path(".")).get_json(QUEUE)) == 16


@pytest.mark.parametrize("size", [0, 17])  # Zenoh panics above 16
def test_a_tx_queue_zenoh_cannot_take_is_refused(size):
    with pytest.raises(pydantic.ValidationError, match="tx_queue_size"):
        Zenoh(tx_queue_size=size)

"""The session's tiny synthetic bag (fixture ``tiny_bag`` of test/conftest.py), decoded."""
from __future__ import annotations

import pytest

from adaptive_lio_sam.sim import BagInfo


@pytest.fixture(scope="session")
def tiny_messages(tiny_bag: BagInfo) -> dict[str, list]:
    """Every message of the tiny bag, deserialized: topic -> [(log_ns, msg), ...]."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([tiny_bag.path]) as reader:
        for conn, log_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((log_ns, reader.deserialize(raw, conn.msgtype)))
    return out

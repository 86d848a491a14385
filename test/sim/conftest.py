"""One tiny synthetic bag for the whole session (generating it takes a few seconds)."""
from __future__ import annotations

import pytest

from adaptive_lio_sam.sim import BagInfo, make_bag


@pytest.fixture(scope="session")
def tiny_bag(tmp_path_factory: pytest.TempPathFactory) -> BagInfo:
    return make_bag(tmp_path_factory.mktemp("sim"), "tiny", seed=0)


@pytest.fixture(scope="session")
def tiny_messages(tiny_bag: BagInfo) -> dict[str, list]:
    """Every message of the tiny bag, deserialized: topic -> [(log_ns, msg), ...]."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([tiny_bag.path]) as reader:
        for conn, log_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((log_ns, reader.deserialize(raw, conn.msgtype)))
    return out

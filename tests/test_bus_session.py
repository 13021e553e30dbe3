"""Bus sessions: the daemon's peer config listens, a client-mode session reaches it over loopback TCP."""

from __future__ import annotations

import pytest
import zenoh

from dmpd.bus import Keys
from dmpd.bus.session import daemon_config
from dmpd.config import ZenohConfig


def test_client_put_reaches_a_ringchannel_subscriber(zenoh_pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    peer, client = zenoh_pair
    keys = Keys()
    sub = peer.declare_subscriber(keys.goal, zenoh.handlers.RingChannel(1))
    # A queryable answering once the subscription is known end to end: put only after the link is up.
    ready = peer.declare_queryable(keys.status, lambda q: q.reply(keys.status, b"up"))
    assert [r.ok.payload.to_bytes() for r in client.get(keys.status, timeout=5.0)] == [b"up"]
    for v in (b"[1,2,3]", b"[0.4,0.1,0.3]"):
        client.put(keys.goal, v)
    seen = [sub.recv().payload.to_bytes()]  # blocks until a sample arrives
    if seen[-1] != b"[0.4,0.1,0.3]":
        seen.append(sub.recv().payload.to_bytes())
    # In order, the newest last; RingChannel(1) may have dropped the first if both arrived before recv.
    assert seen in ([b"[0.4,0.1,0.3]"], [b"[1,2,3]", b"[0.4,0.1,0.3]"])
    ready.undeclare()
    sub.undeclare()


def test_keys_follow_the_prefix() -> None:
    k = Keys("cell3/dmp")
    assert k.goal == "cell3/dmp/goal"
    assert k.motion("wave") == "cell3/dmp/motions/wave"
    assert k.motion_name("cell3/dmp/motions/wave") == "wave"
    with pytest.raises(ValueError, match="prefix"):
        Keys("dmp/*")


def test_missing_zenoh_config_file_is_named() -> None:
    with pytest.raises(ValueError, match=r"zenoh\.config_file"):
        daemon_config(ZenohConfig(config_file="/nonexistent/z.json5"))

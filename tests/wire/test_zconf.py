"""The one Zenoh configuration builder, and the embedded default between real processes."""

from __future__ import annotations

import argparse
import json
import socket
import time

import pytest

from harness import READY_TIMEOUT, Procs, free_endpoint, wait_until
from session import zconf

pytestmark = pytest.mark.process


def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_flags_set_endpoints_mode_and_switch_multicast_off():
    c = zconf.build_config(connect=["tcp/127.0.0.1:17001", "tcp/127.0.0.1:17002"], env={})
    assert _get(c, "mode") == "client"
    assert _get(c, "connect/endpoints") == ["tcp/127.0.0.1:17001", "tcp/127.0.0.1:17002"]
    assert _get(c, "scouting/multicast/enabled") is False
    c = zconf.build_config(listen=["tcp/0.0.0.0:17003"], env={})
    assert _get(c, "mode") == "router" and _get(c, "listen/endpoints") == ["tcp/0.0.0.0:17003"]
    c = zconf.build_config(connect=["tcp/127.0.0.1:17001"], mode="peer", env={})
    assert _get(c, "mode") == "peer"


def test_config_file_from_flag_or_env_and_flags_on_top(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:17010"] }, // comment\n }')
    for conf in (zconf.build_config(config_file=str(f), env={}),
                 zconf.build_config(env={"ZENOH_CONFIG": str(f)})):
        assert _get(conf, "mode") == "peer"
        assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:17010"]
        assert _get(conf, "scouting/multicast/enabled") is False
    conf = zconf.build_config(connect=["tcp/127.0.0.1:17011"], env={"ZENOH_CONFIG": str(f)})
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:17011"]
    f2 = tmp_path / "m.json5"
    f2.write_text('{ scouting: { multicast: { enabled: true } }, connect: { endpoints: ["tcp/1.2.3.4:1"] } }')
    assert _get(zconf.build_config(config_file=str(f2), env={}), "scouting/multicast/enabled") is True


def test_bad_input_is_a_clear_error(tmp_path):
    with pytest.raises(zconf.ZConfError, match="invalid zenoh endpoint"):
        zconf.build_config(connect=["127.0.0.1:7447"], env={})
    with pytest.raises(zconf.ZConfError, match="cannot load zenoh config"):
        zconf.build_config(config_file=str(tmp_path / "missing.json5"), env={})
    with pytest.raises(zconf.ZConfError, match="mode"):
        zconf.build_config(connect=["tcp/127.0.0.1:1"], mode="satellite", env={})
    with pytest.raises(zconf.ZConfError, match="cannot open zenoh session"):
        zconf.open_session(connect=[free_endpoint()])  # nobody listens there


def test_embedded_default_is_router_when_the_port_is_free_else_client():
    ep = free_endpoint()
    env = {"REFCART_ZENOH_ENDPOINT": ep}
    c = zconf.build_config(env=env)
    assert _get(c, "mode") == "router" and _get(c, "listen/endpoints") == [ep]
    host, port = ep.split("/")[1].split(":")
    with socket.socket() as s:
        s.bind((host, int(port)))
        s.listen()
        c = zconf.build_config(env=env)
        assert _get(c, "mode") == "client" and _get(c, "connect/endpoints") == [ep]


def test_cli_flags_are_repeatable():
    p = zconf.add_zenoh_args(argparse.ArgumentParser())
    a = p.parse_args(["--connect", "tcp/a:1", "--connect", "tcp/b:2", "--listen", "tcp/c:3",
                      "--prefix", "x/y"])
    s = zconf.setup_from_args(a)
    assert s.connect == ["tcp/a:1", "tcp/b:2"] and s.listen == ["tcp/c:3"] and s.prefix == "x/y"
    assert zconf.keys_from_args(a).pose("r") == "x/y/r/pose"


def test_publisher_options_follow_the_protocol_qos():
    import zenoh

    ref = zconf.publisher_options("reference")
    assert ref["reliability"] == zenoh.Reliability.RELIABLE
    assert ref["congestion_control"] == zenoh.CongestionControl.BLOCK
    cmd = zconf.publisher_options("cmd")
    assert cmd["congestion_control"] == zenoh.CongestionControl.DROP
    assert cmd["priority"] == zenoh.Priority.REAL_TIME


def test_three_processes_talk_through_the_embedded_default_without_a_router():
    """tracker, sim and send, none given an endpoint: the first becomes the hub, the others connect."""
    env = {"REFCART_ZENOH_ENDPOINT": free_endpoint()}
    group = Procs("test_zconf/embedded")
    try:
        tracker = group.refcart("tracker", "tracker", "--id", "t-embedded", "--prefix", "emb", env=env)
        tracker.wait_ready("tracker t-embedded at", 60)
        sim = group.refcart("sim", "sim", "--robot", "e1", "--prefix", "emb", env=env)
        sim.wait_ready("simulating 1 cart(s)", 60)
        res = group.run("send", "send", "--robot", "e1", "--point", "0.3,0.2", "--prefix", "emb", "--wait",
                        "--timeout", "60", env=env, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr
        assert "accepted" in res.stdout and "succeeded" in res.stdout
    finally:
        group.close()


#: [s] the router is away this long: zenoh's default back-off (tries 1 s, 3 s, 7 s after the loss) would
#: reach it only at the 7 s try, seconds after it is back
ROUTER_AWAY = 4.2
#: [s] a client is back on the router within this of the router's return (RECONNECT_PERIOD_MS, loop time)
BACK_WITHIN = 1.0


def test_a_client_cut_off_from_its_router_is_back_within_a_period_of_its_return():
    """A router restart: the client session built by build_config reconnects at a steady short period,
    so it is back on the restarted router right after it returns (trackers hold their goals only for
    hold_grace), not at the next try of an exponential back-off."""
    import zenoh

    group = Procs("test_zconf/reconnect")
    endpoint = free_endpoint()
    session = None
    try:
        router = ("-m", "session.router", "--listen", endpoint)
        group.python("router", *router).wait_ready("ready ", READY_TIMEOUT)
        session = zenoh.open(zconf.build_config(connect=[endpoint]))

        def linked() -> bool:
            return bool(list(session.info.routers_zid()))

        wait_until(linked, 10, message="client on the router")  # positive control: the link is seen
        group.get("router").kill()
        wait_until(lambda: not linked(), 10, message="client cut off")  # and so is its loss
        t_lost = time.monotonic()
        time.sleep(ROUTER_AWAY)  # the outage itself (no assertion waits on it)
        group.python("router2", *router).wait_ready("ready ", READY_TIMEOUT)
        t_back = time.monotonic()
        wait_until(linked, 30, message="client back on the router")
        back = time.monotonic() - t_back
        print(f"router away {t_back - t_lost:.2f} s, client back {back:.3f} s after it")
        assert back < BACK_WITHIN, back
    finally:
        if session is not None:
            session.close()
        group.close()

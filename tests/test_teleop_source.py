"""The jax-free runtime's edges: the UDP source's addresses and its count of datagrams the
OS dropped, `python -m telegate_jax.deploy --check`, the numpy pelvis-frame twin."""

import socket
import sys
import time

import numpy as np
import pytest

from telegate_jax import robot
from telegate_jax.teleop import loop, source
from telegate_jax.teleop import packet as pk


def _packet(seq):
    return pk.encode(seq, time.time(), np.zeros(3), np.array([1.0, 0, 0, 0]), robot.DEFAULT_JOINT_POS)


def test_udp_addresses_are_checked_and_named():
    with pytest.raises(ValueError, match=r"udp://127.0.0.1:99999: port 99999 is outside 0..65535"):
        source.parse_source("udp://127.0.0.1:99999")
    with pytest.raises(ValueError, match="expected udp://HOST:PORT"):
        source.parse_source("udp://localhost")
    assert source.parse_udp("udp://[::1]:9870") == ("::1", 9870)
    assert source.is_loopback("::1") and source.is_loopback("127.0.0.1")
    with pytest.raises(ValueError, match="not a loopback address"):
        source.UdpSource("8.8.8.8", 9870)


def test_a_port_in_use_names_the_address():
    first = source.UdpSource("127.0.0.1", 0)
    port = first.address[1]
    try:
        with pytest.raises(ValueError, match=rf"udp://127.0.0.1:{port}: cannot listen there"):
            source.UdpSource("127.0.0.1", port)
    finally:
        first.close()


def test_ipv6_loopback_receives():
    if not socket.has_ipv6:
        pytest.skip("no IPv6 here")
    try:
        src = source.UdpSource("::1", 0)
    except ValueError as exc:
        pytest.skip(f"IPv6 loopback unavailable: {exc}")
    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as tx:
            tx.sendto(_packet(0), src.address[:2])
        for _ in range(100):
            if src.poll(0.0) is not None:
                break
            time.sleep(0.01)
        assert src.poll(0.0) is not None and src.stats()["accepted"] == 1
    finally:
        src.close()


@pytest.mark.skipif(source.SO_RXQ_OVFL is None, reason="the OS does not report receive-buffer drops")
def test_datagrams_dropped_by_a_full_receive_buffer_are_counted(monkeypatch):
    """With a small buffer and the reader held up, the kernel drops datagrams: the report
    counts them (the kernel tells with the next datagram that arrives), and received +
    dropped accounts for everything sent."""
    monkeypatch.setattr(source, "RECV_BUFFER", 4096)
    src = source.UdpSource("127.0.0.1", 0)
    sent = 400
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            with src.filter._lock:
                for i in range(sent - 5):    # the reader waits for the lock: nothing drains
                    tx.sendto(_packet(i), src.address)
            time.sleep(0.3)                  # the queued ones are read
            for i in range(sent - 5, sent):  # these carry the kernel's drop count
                tx.sendto(_packet(i), src.address)
        deadline = time.time() + 5
        while time.time() < deadline:
            st = src.stats()
            if st["received"] + (st["kernel_dropped"] or 0) >= sent:
                break
            time.sleep(0.05)
        st = src.stats()
        assert st["kernel_dropped"] > 0
        assert st["received"] + st["kernel_dropped"] == sent
        assert st["recv_buffer_bytes"] >= 4096
        line = loop.format_report({"ticks": 0, "seconds": 0.0, "realtime": True, "stream": {
            **st, "used": 0, "stale_events": 0}, "tracking": {"body_pos_mm": {"mean": None, "p95": None,
            "max": None}, "joint_rad": None, "failed_at_s": None}, "latency_ms": {"p50": None, "p99": None,
            "max": None}, "tick_ms": {"p50": None, "p99": None, "max": None}, "overruns": 0,
            "experts": {}, "switches": 0, "modes": {}})
        assert f"dropped by the OS (full receive buffer of {st['recv_buffer_bytes']} bytes): " \
               f"{st['kernel_dropped']}" in line
    finally:
        src.close()


def test_the_cli_says_what_is_wrong_with_the_source(tmp_path, capsys):
    from telegate_jax.teleop import __main__ as cli

    assert cli.main(["--policy", str(tmp_path), "--source", "udp://127.0.0.1:99999"]) == 2
    assert "error" in capsys.readouterr().err
    assert sys.platform  # the message itself: test_udp_addresses_are_checked_and_named


def test_deploy_check_validates_summarises_and_times_a_policy(tmp_path, capsys):
    from pathlib import Path

    from telegate_jax import deploy

    model = Path(__file__).resolve().parents[1] / "models" / "walk_run"
    assert deploy.main(["--policy", str(model), "--check", "--repeats", "20"]) == 0
    out = capsys.readouterr().out
    assert "expert policy, experts ['walk_run']" in out and "one step (observation -> action): p50" in out
    assert deploy.main(["--policy", str(tmp_path)]) == 2
    assert f"{tmp_path / 'policy.json'}" in capsys.readouterr().err


def test_body_pos_local_numpy_twin_matches_the_env_s():
    import jax.numpy as jnp

    from telegate_jax import deploy
    from telegate_jax.envs import frames

    rng = np.random.default_rng(0)
    pos = rng.normal(size=(robot.NUM_BODIES, 3))
    quat = rng.normal(size=(robot.NUM_BODIES, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    np.testing.assert_allclose(deploy.body_pos_local(pos, quat),
                               np.asarray(frames.body_pos_local(jnp.asarray(pos), jnp.asarray(quat))),
                               atol=1e-5)

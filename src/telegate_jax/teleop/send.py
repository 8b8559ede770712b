"""Stream a motion clip as reference packets, as a mocap + retargeting pipeline would.

    python -m telegate_jax.teleop.send --clip walk.csv --to udp://127.0.0.1:9870 [--rate 50] [--loop]

Each send takes the clip's newest frame at that time (the clip is resampled to 50 Hz on
load), so a --rate other than 50 repeats or skips frames like a real pipeline running at
that rate; seq counts packets, the timestamp is the sender's wall clock.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time

import numpy as np

from telegate_jax.teleop import packet as pk
from telegate_jax.teleop.source import parse_udp


def clip_packets(root_pos, root_quat, joint_pos, fps, rate, seconds=None, loop=False, seq0=0):
    """(send time offset, packet bytes without its stamp) generator over the clip."""
    n = len(joint_pos)
    total = seconds if seconds is not None else (None if loop else (n - 1) / fps)
    i = 0
    while total is None or i / rate <= total + 1e-9:
        t = i / rate
        k = int(np.floor(t * fps + 1e-9))  # the newest frame at send time
        k = k % n if loop else min(k, n - 1)
        yield t, seq0 + i, (root_pos[k], root_quat[k], joint_pos[k])
        i += 1


def send_clip(sock, address, root_pos, root_quat, joint_pos, fps=50.0, rate=50.0, seconds=None,
              loop=False, clock=time.monotonic, stop=None) -> int:
    """Send the clip in real time; returns the number of packets sent."""
    start = clock()
    sent = 0
    for t, seq, (p, q, j) in clip_packets(root_pos, root_quat, joint_pos, fps, rate, seconds, loop):
        if stop is not None and stop.is_set():
            break
        wait = start + t - clock()
        if wait > 0:
            time.sleep(wait)
        sock.sendto(pk.encode(seq, time.time(), p, q, j), address)
        sent += 1
    return sent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m telegate_jax.teleop.send",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--clip", required=True, help="motion file (csv/pkl/npz)")
    ap.add_argument("--to", default="udp://127.0.0.1:9870", help="udp://HOST:PORT of the teleop loop")
    ap.add_argument("--rate", type=float, default=50.0, help="packets per second")
    ap.add_argument("--fps", type=float, default=None, help="frame rate of a CSV clip without a sidecar")
    ap.add_argument("--loop", action="store_true", help="repeat the clip until Ctrl-C")
    ap.add_argument("--seconds", type=float, default=None, help="stop after this long")
    args = ap.parse_args(argv)
    from telegate_jax.motion import formats

    try:
        address = parse_udp(args.to)
        clip = formats.load_clip(args.clip, fps=args.fps)
    except (ValueError, OSError) as exc:
        print(f"send: error: {exc}", file=sys.stderr)
        return 2
    if args.rate <= 0 or not np.isfinite(args.rate):
        print("send: error: --rate must be positive", file=sys.stderr)
        return 2
    try:
        family, _, _, _, address = socket.getaddrinfo(*address, type=socket.SOCK_DGRAM)[0]
    except OSError as exc:
        print(f"send: error: {args.to}: cannot resolve the address ({exc})", file=sys.stderr)
        return 2
    sock = socket.socket(family, socket.SOCK_DGRAM)
    print(f"send: {clip.name} ({clip.seconds:.1f} s at {clip.fps:g} Hz) to {args.to} at {args.rate:g} Hz",
          file=sys.stderr)
    try:
        n = send_clip(sock, address, clip.root_pos, clip.root_quat, clip.joint_pos, clip.fps, args.rate,
                      args.seconds, args.loop)
    except KeyboardInterrupt:
        n = None
    finally:
        sock.close()
    print(f"send: done{'' if n is None else f', {n} packets'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Reference streams for the teleop loop: UDP (a live mocap pipeline) or a file replay.

Both deliver `Frame`s through one `PacketFilter`, which validates every datagram
(`packet.decode`) and keeps the stream in order:

- counted and dropped: invalid packets (by reason), duplicates (the seq just accepted),
  reordered packets (older than the newest accepted: using them would step back in time);
- counted, kept: late packets, whose one-way delay exceeds the smallest delay seen so far
  by more than `late_s` (one 50 Hz period); relative delays need no clock sync;
- lost: sequence numbers skipped by an accepted packet (a reordered packet that shows up
  later counts as lost too);
- a sender restart (seq back to 0) is taken as a new stream after `restart_after`
  consecutive "reordered" packets, so a restarted pipeline is not locked out.

`UdpSource` binds 127.0.0.1 unless told otherwise (a non-loopback address needs
`allow_remote=True`; IPv6 as `udp://[::1]:PORT`) and reads the socket on its own thread,
so a flood of junk costs the control loop no time but a lock; `poll()` returns the
newest accepted frame. Its receive buffer is sized explicitly (`RECV_BUFFER`; the size
the kernel granted is reported), and where the OS offers it (Linux `SO_RXQ_OVFL`) the
datagrams the kernel dropped because that buffer was full are counted as
`kernel_dropped` (None where the OS cannot tell; the kernel reports a drop with the next
datagram that arrives).
`FileSource` replays a clip at 50 Hz on the loop's clock (wall time with --realtime,
simulated time otherwise), encoding each frame as a packet so it takes the same path.
"""

from __future__ import annotations

import ipaddress
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from telegate_jax.teleop import packet as pk

SEQ_MOD = 1 << 32
RECV_BUFFER = 1 << 22          # bytes asked of the kernel: ~25,000 packets, 8 min at 50 Hz
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)


@dataclass(frozen=True)
class Frame:
    seq: int
    stamp: float            # sender clock, s
    recv: float             # receiver clock (the loop's), s
    root_pos: np.ndarray
    root_quat: np.ndarray
    joint_pos: np.ndarray


@dataclass
class StreamStats:
    received: int = 0
    accepted: int = 0
    invalid: dict = field(default_factory=lambda: {r: 0 for r in pk.REASONS})
    duplicate: int = 0
    reordered: int = 0
    lost: int = 0
    late: int = 0
    restarts: int = 0
    kernel_dropped: int | None = None     # datagrams the OS dropped (full receive buffer)

    @property
    def dropped(self) -> int:
        return sum(self.invalid.values()) + self.duplicate + self.reordered

    def as_dict(self) -> dict:
        return {"received": self.received, "accepted": self.accepted, "dropped": self.dropped,
                "invalid": dict(self.invalid), "duplicate": self.duplicate, "reordered": self.reordered,
                "lost": self.lost, "late": self.late, "restarts": self.restarts,
                "kernel_dropped": self.kernel_dropped}


def seq_delta(new: int, old: int) -> int:
    """Signed serial-number difference new - old modulo 2^32 (RFC 1982)."""
    d = (new - old) % SEQ_MOD
    return d - SEQ_MOD if d >= SEQ_MOD // 2 else d


class PacketFilter:
    """Validation and ordering of one stream; thread-safe."""

    def __init__(self, *, late_s: float = 0.02, restart_after: int = 25):
        self.stats = StreamStats()
        self.late_s, self.restart_after = late_s, restart_after
        self.latest: Frame | None = None
        self._min_delay = np.inf
        self._out_of_order = 0
        self._lock = threading.Lock()

    def feed(self, data: bytes, recv: float, wall: float | None = None) -> Frame | None:
        """Take one datagram received at `recv` (loop clock; `wall`: the clock comparable
        to the sender's stamps, default `recv`). Returns the frame if accepted."""
        with self._lock:
            self.stats.received += 1
            try:
                p = pk.decode(data)
            except pk.PacketError as exc:
                self.stats.invalid[exc.reason] += 1
                return None
            except Exception:  # noqa: BLE001 - never let one datagram stop the stream
                self.stats.invalid["size"] += 1
                return None
            if self.latest is not None:
                d = seq_delta(p.seq, self.latest.seq)
                if d == 0:
                    self.stats.duplicate += 1
                    return None
                if d < 0:
                    self._out_of_order += 1
                    if self._out_of_order < self.restart_after:
                        self.stats.reordered += 1
                        return None
                    self.stats.restarts += 1  # the sender started over: a new stream
                else:
                    self.stats.lost += d - 1
            self._out_of_order = 0
            delay = (recv if wall is None else wall) - p.stamp
            if delay - self._min_delay > self.late_s:
                self.stats.late += 1
            self._min_delay = min(self._min_delay, delay)
            self.stats.accepted += 1
            self.latest = Frame(p.seq, p.stamp, recv, p.root_pos, p.root_quat, p.joint_pos)
            return self.latest

    def snapshot(self) -> tuple[Frame | None, dict]:
        with self._lock:
            return self.latest, self.stats.as_dict()


# ---------------------------------------------------------------- UDP

def is_loopback(host: str) -> bool:
    try:
        infos = socket.getaddrinfo(host, None, proto=socket.IPPROTO_UDP)
        return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)
    except (OSError, ValueError):
        return False


def parse_udp(spec: str) -> tuple[str, int]:
    """`udp://HOST:PORT` or `udp://[IPV6]:PORT` -> (host, port), checked."""
    rest = spec[len("udp://"):]
    if rest.startswith("["):
        host, sep, port = rest[1:].partition("]:")
    else:
        host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"{spec}: expected udp://HOST:PORT (IPv6: udp://[ADDRESS]:PORT)")
    if not 0 <= int(port) < 65536:
        raise ValueError(f"{spec}: port {port} is outside 0..65535")
    return host, int(port)


class UdpSource:
    """Receive reference packets on host:port on a background thread."""

    realtime_only = True

    def __init__(self, host: str = "127.0.0.1", port: int = 9870, *, allow_remote: bool = False,
                 filter: PacketFilter | None = None, clock=time.monotonic):
        where = f"udp://[{host}]:{port}" if ":" in host else f"udp://{host}:{port}"
        if not 0 <= port < 65536:
            raise ValueError(f"{where}: port {port} is outside 0..65535")
        if not allow_remote and not is_loopback(host):
            raise ValueError(f"{where}: not a loopback address; the robot listens on "
                             "127.0.0.1 unless you pass --allow-remote")
        self.filter = filter or PacketFilter()
        self.clock = clock
        try:
            family, _, _, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except OSError as exc:
            raise ValueError(f"{where}: cannot resolve the address ({exc})") from None
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER)
        except OSError:
            pass
        self.recv_buffer = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self._overflow = False
        if SO_RXQ_OVFL is not None:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
                self._overflow = True
                self.filter.stats.kernel_dropped = 0
            except OSError:
                pass
        try:
            self.sock.bind(addr)
        except OSError as exc:
            self.sock.close()
            raise ValueError(f"{where}: cannot listen there ({exc.strerror or exc}; another "
                             "program may hold the port)") from None
        self.sock.settimeout(0.05)
        self.address = self.sock.getsockname()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="teleop-udp", daemon=True)
        self._thread.start()

    def _run(self):
        space = socket.CMSG_SPACE(4) if self._overflow else 0
        while not self._stop.is_set():
            try:
                data, ancillary, _, _ = self.sock.recvmsg(65536, space)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    break
                continue
            for level, kind, payload in ancillary:
                if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(payload) >= 4:
                    # the kernel's count of datagrams dropped on this socket since it opened
                    with self.filter._lock:
                        self.filter.stats.kernel_dropped = struct.unpack("I", payload[:4])[0]
            self.filter.feed(data, self.clock(), time.time())

    def poll(self, now: float) -> Frame | None:
        return self.filter.snapshot()[0]

    @property
    def finished(self) -> bool:
        return False

    def stats(self) -> dict:
        return {**self.filter.snapshot()[1], "recv_buffer_bytes": self.recv_buffer}

    def close(self):
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


# ---------------------------------------------------------------- file replay

class FileSource:
    """Replay a clip's frames (50 Hz) as packets on the loop's clock, from its first poll."""

    realtime_only = False

    def __init__(self, root_pos, root_quat, joint_pos, fps: float = 50.0, name: str = "clip"):
        self.fps, self.name = float(fps), name
        self.packets = [pk.encode(i, i / self.fps, p, q, j)
                        for i, (p, q, j) in enumerate(zip(root_pos, root_quat, joint_pos))]
        self.filter = PacketFilter()
        self._start = None
        self._next = 0

    @classmethod
    def from_file(cls, path, fps=None) -> FileSource:
        from telegate_jax.motion import formats  # numpy/scipy/mujoco; only for file replay

        clip = formats.load_clip(path, fps=fps)
        return cls(clip.root_pos, clip.root_quat, clip.joint_pos, clip.fps, clip.name)

    @property
    def seconds(self) -> float:
        return len(self.packets) / self.fps

    def poll(self, now: float) -> Frame | None:
        if self._start is None:
            self._start = now
        due = min(int(np.floor((now - self._start) * self.fps + 1e-6)), len(self.packets) - 1)
        while self._next <= due:
            t = self._start + self._next / self.fps
            self.filter.feed(self.packets[self._next], t)
            self._next += 1
        return self.filter.latest

    @property
    def finished(self) -> bool:
        return self._next >= len(self.packets)

    def stats(self) -> dict:
        return self.filter.snapshot()[1]

    def close(self):
        pass


def parse_source(spec: str, *, fps=None, allow_remote=False):
    """`file:PATH` or `udp://HOST:PORT` -> a source."""
    if spec.startswith("file:"):
        return FileSource.from_file(spec[5:], fps=fps)
    if spec.startswith("udp://"):
        host, port = parse_udp(spec)
        return UdpSource(host, port, allow_remote=allow_remote)
    raise ValueError(f"{spec}: expected file:CLIP or udp://HOST:PORT")

"""A python-can bus between processes on one host: CAN frames as UDP datagrams to a multicast group on loopback only.

python-can's own `virtual` bus does not cross processes and its `udp_multicast` bus joins the
group on every interface (frames would leave the host) and needs msgpack. This one binds the
group to 127.0.0.1 with TTL 0, so frames never leave the machine, and packs each frame into a
fixed 18-byte datagram (sender id, socketcan-style id word, dlc, 8 data bytes). Like a real
CAN controller it does not deliver a node's own frames back to it. Error frames travel too, so
a test can inject a bus-off the way socketcan reports one (`CAN_ERR_BUSOFF` in the id word).

Channel: ``"GROUP:PORT"``, e.g. ``"239.255.67.1:43200"``; pick a free port per test run so
parallel runs do not hear each other.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time

import can

# socketcan's flag bits in the 32-bit id word
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_ERR_BUSOFF = 0x00000040  # error class: bus off (linux/can/error.h)

_FRAME = struct.Struct("<IIB x8s")  # sender, id word, dlc, pad, data
_LOOPBACK = socket.inet_aton("127.0.0.1")


def parse_channel(channel: str) -> tuple[str, int]:
    group, _, port = str(channel).rpartition(":")
    if not group or not port.isdigit():
        raise can.CanInitializationError(f"loopback channel must be 'GROUP:PORT', got {channel!r}")
    if not socket.inet_aton(group)[0] & 0xF0 == 0xE0:
        raise can.CanInitializationError(f"loopback channel group {group!r} is not an IPv4 multicast address")
    return group, int(port)


class LoopbackBus(can.BusABC):
    """Cross-process CAN bus on 127.0.0.1 multicast; every node on the same GROUP:PORT hears every frame."""

    def __init__(self, channel: str = "239.255.67.1:43200", receive_own_messages: bool = False, **kwargs) -> None:
        group, port = parse_channel(channel)
        self._dest = (group, port)
        self._own = receive_own_messages
        # random per-bus id: drops our own datagrams that multicast loop delivers back to us
        self._sender = int.from_bytes(os.urandom(4), "little") ^ os.getpid()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.bind((group, port))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(group) + _LOOPBACK)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, _LOOPBACK)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)  # never leaves the host
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)  # other local nodes hear it
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(f"loopback bus {channel}: {exc}") from exc
        self._sock = sock
        self._out = bytearray(_FRAME.size)
        self._in = bytearray(64)
        self.channel = channel
        self.channel_info = f"loopback multicast {group}:{port}"
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        word = msg.arbitration_id & CAN_EFF_MASK
        if msg.is_extended_id:
            word |= CAN_EFF_FLAG
        if msg.is_remote_frame:
            word |= CAN_RTR_FLAG
        if msg.is_error_frame:
            word |= CAN_ERR_FLAG
        _FRAME.pack_into(self._out, 0, self._sender, word, msg.dlc, bytes(msg.data))
        try:
            self._sock.sendto(self._out, self._dest)
        except OSError as exc:
            raise can.CanOperationError(f"loopback send failed: {exc}") from exc

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        sock = self._sock
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                n = sock.recv_into(self._in)
            except BlockingIOError:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None, False
                try:
                    ready, _, _ = select.select([sock], [], [], left)
                except (OSError, ValueError) as exc:
                    raise can.CanOperationError(f"loopback receive failed: {exc}") from exc
                if not ready:
                    return None, False
                continue
            except OSError as exc:
                raise can.CanOperationError(f"loopback receive failed: {exc}") from exc
            if n != _FRAME.size:
                continue  # not one of ours
            sender, word, dlc, data = _FRAME.unpack_from(self._in)
            if sender == self._sender and not self._own:
                continue
            dlc = min(dlc, 8)
            return can.Message(
                timestamp=time.time(),
                arbitration_id=word & CAN_EFF_MASK,
                is_extended_id=bool(word & CAN_EFF_FLAG),
                is_remote_frame=bool(word & CAN_RTR_FLAG),
                is_error_frame=bool(word & CAN_ERR_FLAG),
                dlc=dlc,
                data=data[:dlc],
                channel=self.channel,
                check=False,
            ), False

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self._sock.close()

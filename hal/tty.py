"""Non-blocking reads of a serial port that never wait: ask the tty how much it holds, read only that.

A read() that finds the tty empty waits for the kernel's flip-buffer worker to finish
(n_tty_read -> tty_buffer_flush_work), which stalled the 1 kHz tick 1-3 ms whenever that worker
was not scheduled at once (ARCHITECTURE.md, "tty reads"). So the reader asks first (TIOCINQ)
and reads only what is there, into one buffer allocated once. Ports without a plain file
descriptor (pyserial URLs such as loop:// or socket://) go through pyserial's in_waiting.
"""

from __future__ import annotations

import array
import fcntl
import os
import termios

RX_SIZE = 1 << 14  # 16 KiB: ~270 sample frames, a 0.27 s stall of the loop
RX_READS = 8  # at most this many reads per call (drain a backlog without looping forever)


class PortReader:
    """Reads whatever an open pyserial port holds, without blocking; `pump(feed)` hands it to feed(buf, n)."""

    __slots__ = ("ser", "fd", "rx", "rx_list", "inq")

    def __init__(self, ser):
        self.ser = ser
        try:
            self.fd = ser.fileno()
        except Exception:  # URL handlers (loop://, socket://) have no plain fd
            self.fd = -1
        self.rx = bytearray(RX_SIZE)
        self.rx_list = [self.rx]
        self.inq = array.array("i", [0])  # TIOCINQ result: bytes the tty holds for us

    def pump(self, feed) -> int:
        """Everything available now (at most RX_READS buffers) through `feed`; returns the bytes read.
        I/O errors propagate (the caller marks the link dead)."""
        total = 0
        fd = self.fd
        for _ in range(RX_READS):
            if fd >= 0:
                fcntl.ioctl(fd, termios.TIOCINQ, self.inq, True)
                if not self.inq[0]:
                    break
                try:
                    n = os.readv(fd, self.rx_list)
                except BlockingIOError:
                    n = 0
                if n <= 0:
                    break
                total += n
                feed(self.rx, n)
                if n < RX_SIZE:
                    break
            else:
                k = self.ser.in_waiting
                if not k:
                    break
                data = self.ser.read(min(k, RX_SIZE))
                total += len(data)
                feed(data, len(data))
                if len(data) < RX_SIZE:
                    break
        return total

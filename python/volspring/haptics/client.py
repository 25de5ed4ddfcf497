"""A device's side of the haptic bridge::

    with vs.haptics.Client("127.0.0.1", 7777) as dev:
        fx, fy, fz = dev.exchange((x, y, z))   # m in, N out

One DEVICE datagram out, the FORCE reply with the same sequence back
(docs/haptics.md). Replies to earlier, timed-out exchanges are skipped by
their sequence number, so a late datagram never hands back an old force.
"""
from __future__ import annotations

import socket
import time
from typing import Optional, Sequence, Tuple

from . import protocol as P

__all__ = ["Client", "HapticsTimeout", "BridgeError"]


class HapticsTimeout(TimeoutError):
    """No reply within the client's timeout (the bridge is not running, or
    is busy, or the datagram was lost): render zero force."""


class BridgeError(RuntimeError):
    """The bridge refused a datagram (an ERROR reply); ``code`` is its ERROR_* value."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


class Client:
    """A UDP client of the bridge at ``host``:``port``.

    ``timeout`` (s) bounds each :meth:`exchange`; a device's servo loop
    should render zero force when it passes (the bridge's watchdog does
    the same on its side, docs/haptics.md)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 7777, timeout: float = 0.1):
        if not (timeout > 0):
            raise ValueError(f"timeout = {timeout!r} s must be positive")
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        # connect(): the kernel drops datagrams from anyone but the bridge
        self.sock.connect((host, int(port)))
        self.timeout = float(timeout)
        self.sequence = 0
        self.address = (host, int(port))

    # ---------------------------------------------------------------- sending
    def send(self, position: Sequence[float], buttons: int = 0, flags: int = 0) -> int:
        """Send one DEVICE datagram without waiting; returns its sequence number."""
        self.sequence += 1
        data = P.pack_device(self.sequence, time.monotonic_ns(), position, buttons, flags)
        try:
            self.sock.send(data)
        except ConnectionRefusedError:
            # an earlier datagram's "port unreachable", reported on this call: nobody
            # listened then; send again (the receive times out if nobody listens now)
            self.sock.send(data)
        return self.sequence

    def receive(self, sequence: int, timeout: Optional[float] = None) -> P.ForceReply:
        """The FORCE reply to ``sequence``; older replies are skipped.
        Raises :class:`HapticsTimeout` or :class:`BridgeError`."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise HapticsTimeout(f"no reply from the haptics bridge at {self.address[0]}:{self.address[1]} "
                                     f"within {self.timeout * 1e3:g} ms (is `volspring haptics` running?)")
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(256)
            except socket.timeout:
                continue
            except ConnectionRefusedError:
                # ICMP port unreachable for an earlier datagram: nobody listens (yet)
                time.sleep(min(left, 0.005))
                continue
            try:
                reply = P.unpack_reply(data)
            except P.ProtocolError:
                continue  # not for us: keep waiting for the real reply
            if reply.sequence != sequence:
                continue
            if isinstance(reply, P.ErrorReply):
                raise BridgeError(f"the haptics bridge refused the datagram: {reply.message}", reply.code)
            return reply

    # ---------------------------------------------------------------- exchanges
    def exchange_full(self, position: Sequence[float], buttons: int = 0, flags: int = 0) -> P.ForceReply:
        """Send the device position (m) and return the whole reply
        (force N, status bits, echoed timestamps, loop rate)."""
        return self.receive(self.send(position, buttons, flags))

    def exchange(self, position: Sequence[float], buttons: int = 0) -> Tuple[float, float, float]:
        """Send the device position (m), return the force on the device (N)."""
        return self.exchange_full(position, buttons).force

    def release(self) -> Optional[P.ForceReply]:
        """Lift the tool (the device leaves or clutches); None when no reply came."""
        try:
            return self.exchange_full((0.0, 0.0, 0.0), flags=P.FLAG_RELEASE)
        except (HapticsTimeout, BridgeError, OSError):
            return None

    def reset(self, position: Sequence[float]) -> P.ForceReply:
        """Ask the bridge to bring a faulted loop back to rest and resume."""
        return self.exchange_full(position, flags=P.FLAG_RESET)

    def close(self) -> None:
        if self.sock.fileno() >= 0:
            self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.sock.fileno() >= 0:
            self.release()
        self.close()
        return False

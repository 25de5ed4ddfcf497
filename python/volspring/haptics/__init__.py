"""Haptic devices on the real-time loop over UDP (docs/haptics.md).

    import volspring as vs
    with vs.haptics.Client("127.0.0.1", 7777) as dev:      # `volspring haptics` serves it
        fx, fy, fz = dev.exchange((0.0, 0.0, 0.055))       # device position m -> force N

:mod:`.protocol` is the datagram format, :mod:`.client` the device side,
:mod:`.recorded` a device that replays a recorded trajectory (tests,
latency). The bridge itself is an app: :mod:`volspring.apps.haptics`.
"""
from .client import BridgeError, Client, HapticsTimeout  # noqa: F401
from .protocol import ForceReply, ProtocolError  # noqa: F401
from .recorded import RecordedDevice, Recording, press_cycle  # noqa: F401
from . import protocol  # noqa: F401

__all__ = ["Client", "HapticsTimeout", "BridgeError", "ForceReply", "ProtocolError", "RecordedDevice",
           "Recording", "press_cycle", "protocol"]

"""The browser demo server: :mod:`.protocol` (the wire format),
:mod:`.host` (the hosted simulation), :mod:`.app` (the Starlette app,
``serve`` and ``ServerThread``)."""
from .app import (FRAME_WINDOW, LOCAL_HOSTS, MAX_QUEUED_BYTES, MAX_UPLOAD_BYTES,  # noqa: F401
                  MAX_UPLOAD_NODES, SEND_TIMEOUT, STREAM_HZ, WEB_DIR, ServerThread, create_app,
                  free_port, serve, viewer_dir)
from .host import DEFAULTS, MODELS, SimulationHost, builtin_model, fixed_region  # noqa: F401
from .protocol import (FRAME_HEADER, FRAME_MAGIC, HEADER_BYTES, LIMITS, MAX_MESSAGE_BYTES,  # noqa: F401
                       BadMessage, pack_frame, parse_frame, parse_message)

__all__ = ["create_app", "serve", "free_port", "ServerThread", "WEB_DIR", "viewer_dir", "MAX_UPLOAD_BYTES",
           "MAX_UPLOAD_NODES", "LOCAL_HOSTS", "MAX_QUEUED_BYTES", "SEND_TIMEOUT", "STREAM_HZ", "FRAME_WINDOW", "DEFAULTS", "MODELS", "SimulationHost", "builtin_model",
           "fixed_region", "FRAME_HEADER", "FRAME_MAGIC", "HEADER_BYTES", "LIMITS", "MAX_MESSAGE_BYTES",
           "BadMessage", "pack_frame", "parse_frame", "parse_message"]

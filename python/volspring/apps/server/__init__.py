"""The browser demo server: :mod:`.protocol` (the wire format),
:mod:`.host` (the hosted simulation), :mod:`.app` (the Starlette app,
``serve`` and ``ServerThread``)."""
from .app import (FRAME_WINDOW, MAX_UPLOAD_BYTES, STREAM_HZ, WEB_DIR, ServerThread,  # noqa: F401
                  create_app, free_port, serve)
from .host import DEFAULTS, MODELS, SimulationHost, builtin_model, fixed_region  # noqa: F401
from .protocol import (FRAME_HEADER, FRAME_MAGIC, HEADER_BYTES, LIMITS, MAX_MESSAGE_BYTES,  # noqa: F401
                       BadMessage, pack_frame, parse_frame, parse_message)

__all__ = ["create_app", "serve", "free_port", "ServerThread", "WEB_DIR", "MAX_UPLOAD_BYTES",
           "STREAM_HZ", "FRAME_WINDOW", "DEFAULTS", "MODELS", "SimulationHost", "builtin_model",
           "fixed_region", "FRAME_HEADER", "FRAME_MAGIC", "HEADER_BYTES", "LIMITS", "MAX_MESSAGE_BYTES",
           "BadMessage", "pack_frame", "parse_frame", "parse_message"]

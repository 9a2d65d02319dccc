"""The message catalogue and its codec: encode with E2E protection, decode under supervision.

Pure code: no sockets, no clocks. Times are passed in by the caller.
"""

from bench.codec.catalogue import Catalogue, CatalogueError, MessageSpec, SignalSpec
from bench.codec.encoder import EncodeError, Encoder
from bench.codec.receiver import Frame, Receiver, Rejection

__all__ = [
    "Catalogue",
    "CatalogueError",
    "EncodeError",
    "Encoder",
    "Frame",
    "MessageSpec",
    "Receiver",
    "Rejection",
    "SignalSpec",
]

"""The impairment gateway between the plant segment and the vehicle segment.

``impairment``: what happens to one frame (pure); ``host``: the heap of frames in flight and
the gateway's heartbeat (pure); ``__main__``: the gateway process and its flags.
"""

from bench.gateway.host import GatewayHost
from bench.gateway.impairment import Impairment, ImpairmentModel

__all__ = ["GatewayHost", "Impairment", "ImpairmentModel"]

"""Braking HIL bench: the plumbing that turns the node packages into a test bench.

Sub-packages, each with one job:

* ``bench.codec``: the DBC message catalogue, E2E protection, encode / supervised decode;
* ``bench.runtime``: the pure node host and the real-time runner around it;
* ``bench.transport``: opening the two bus segments (vcan, udp_multicast, any python-can bus);
* ``bench.cli``: the ``bench`` command and its subcommands.
"""

__version__ = "0.1.0"

"""The impairment gateway between the plant segment and the vehicle segment.

``setup``: what it is told (the schema of a scenario's ``[gateway]`` table); ``impairment``:
what happens to one frame (pure); ``host``: the heap of frames in flight and the gateway's
heartbeat (pure); ``flags``: the impairment flags; ``__main__``: the gateway process.
"""

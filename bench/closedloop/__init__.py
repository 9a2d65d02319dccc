"""A fast rig for the cores: the plant's and the brake unit's pure cores wired directly in
one process, the crossing signals delayed and noised the way the gateway does it, no bus and
no codec; and what is measured on it (the estimators' accuracy, the available adhesion, the
WSP-test measures, the vehicle segment's frames).

It is what the tests of the WSP and the estimators and the benchmarks drive when a whole
stop must run in seconds. The bench's own rigs are the real-time processes and the
lock-step (``bench.rig``); this one leaves out their plumbing on purpose.
"""

"""The rig: what a run is made of, and the two ways of running it.

* ``plan``: the rig plan, a pure description built once from scenario, gateway set-up and
  vehicle (which nodes, their parameters, segments, start order);
* ``monitor``: the run monitor, a pure object fed decoded frames and a time (progress, stop
  detection, runs that cannot work);
* ``processes`` and ``policy``: the plan rendered as OS processes, and what to do when one
  of them fails mid-run;
* ``supervisor``: a real-time run of the plan;
* ``lockstep``: the same plan rendered as hosts in one process on a virtual clock.
"""

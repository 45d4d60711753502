"""GPU ensembles: many runs of one scene size stepped together on one device (issue 15).

* ``kernel``: the step on the device, one thread block per replica, from the CPU engine's own law,
  geometry and integrator functions (Numba compiles them for CUDA from the same source);
* ``batch``: the scenes' state packed for a launch and copied back (the ``Scene`` stays its owner);
* ``coordinator``: each run's whole protocol in a thread of its own, their steps met in shared
  launches (``Ensemble``, ``run_ensemble``);
* ``device``: whether a GPU (or Numba's CUDA simulator) is there.

Sweeps use it with ``tiltdem sweep FILE --backend gpu`` (``sweeps.gpu``). Nothing here is imported
by the CPU path, and importing it compiles nothing.
"""

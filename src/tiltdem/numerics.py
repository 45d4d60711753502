"""Compilation options shared by every Numba kernel.

* ``cache=True``: compiled once per machine, then loaded from disk (``__pycache__``).
* ``error_model="numpy"``: division by zero gives inf/nan instead of raising, so loops stay simple.
* ``fastmath={"contract"}``: only fused multiply-add contraction (about 20 % faster contact loops).
  No reassociation and no NaN/inf assumptions, so the blow-up check still sees NaN, and results are
  bit-identical run to run on the same CPU and Numba version. A CPU without FMA rounds differently
  (last bits), which is why bit-equality is promised per machine, not across machines.
"""

KERNEL = dict(cache=True, error_model="numpy", fastmath={"contract"})

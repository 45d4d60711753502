"""Names of the engine's reported columns, in their order; plain Python (no kernels), so that the
I/O and analysis layers can read them without compiling anything.

* ``ENERGY_COLUMNS``: the energy balance's terms [J] (``engine.energy``), table and trace columns.
* ``TRACE_COLUMNS``: the trace's columns (``engine.loop``): t [s], E_kinetic [J], N_active, then the
  energy terms.
"""

ENERGY_COLUMNS = ("E_kin_trans", "E_kin_rot", "E_el_normal", "E_el_tangential", "E_grav", "W_shake", "W_extraction",
                  "D_normal", "D_tangential", "D_sliding", "D_cundall", "E_removed", "E_integrator", "E_residual",
                  "E_scale")
TRACE_COLUMNS = ("t", "E_kinetic", "N_active") + ENERGY_COLUMNS

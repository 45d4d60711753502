"""Is there a device to run ensembles on? One line that says so, or says why not."""

from __future__ import annotations

import importlib.util
import os

INSTALL_HINT = "install the extra (pip install \".[gpu]\") on a machine with an NVIDIA GPU and its driver"


def simulator() -> bool:
    """Numba's CUDA simulator is on (``NUMBA_ENABLE_CUDASIM=1``: the kernels run as Python on the CPU)."""
    return os.environ.get("NUMBA_ENABLE_CUDASIM", "0") not in ("", "0")


def gpu_status() -> tuple[bool, str]:
    """(usable, what): the GPU found, or why none can be used."""
    try:
        from numba import cuda
    except Exception as exc:  # noqa: BLE001 - any failure to load the CUDA target means no GPU
        return False, f"Numba's CUDA target does not load ({type(exc).__name__}: {exc}); {INSTALL_HINT}"
    if simulator():
        return True, "Numba's CUDA simulator (NUMBA_ENABLE_CUDASIM=1: correct but very slow, for tests)"
    if importlib.util.find_spec("numba_cuda") is None:  # Numba's own, older CUDA target
        return False, ("numba-cuda is not installed (Numba's own CUDA target does not compile the engine's "
                       f"functions for the device: min and max of floats); {INSTALL_HINT}")
    try:
        if not cuda.is_available():
            return False, f"no CUDA GPU found; {INSTALL_HINT}"
        dev = cuda.get_current_device()
        name = dev.name.decode() if isinstance(dev.name, bytes) else str(dev.name)
        return True, f"{name} (compute capability {dev.compute_capability[0]}.{dev.compute_capability[1]})"
    except Exception as exc:  # noqa: BLE001 - a driver that fails to start: no GPU
        return False, f"the CUDA driver does not start ({type(exc).__name__}: {exc}); {INSTALL_HINT}"

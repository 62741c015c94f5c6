"""One compute thread per process: workers run side by side on the cores, not inside each other."""

from __future__ import annotations

import os

_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded() -> None:
    """Limit torch and the BLAS behind numpy/scipy to one thread, here and in child processes.

    Oversubscription (each of N processes using every core) cost a factor of ~4 in throughput
    on the 2-core development machine.
    """
    for name in _VARIABLES:
        os.environ[name] = "1"  # inherited by spawned workers before they import numpy
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(1)

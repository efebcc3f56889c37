"""The suite runs one pytest-xdist process per core, so each process computes on one thread: the kernels' own
thread split (``MULTISCOPE_THREADS``) and OpenBLAS's would only oversubscribe the cores. Results do not depend
on either (the split is by slices, and the tests that hold the split to the serial answer set it themselves)."""

import os

for _name in ("MULTISCOPE_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

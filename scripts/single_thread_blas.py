"""Imported first by the scripts that time or compare solvers: OpenBLAS reads
``OPENBLAS_NUM_THREADS`` when numpy loads it, so this has to run before any numpy import (a value
already set in the environment wins)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

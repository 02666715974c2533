"""Imported first by the solver benchmark: one OpenBLAS and one OpenMP thread (torch's), set
before numpy and torch load (a value already set in the environment wins)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

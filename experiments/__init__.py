"""The experiment record beside the product: the pipeline that rebuilds the shipped models
(``pipeline``, ``mpc_collect``, ``pretrained``) and the helpers the scripts and examples share.

It may import ``acrkn_mpc``, ``learned_models``, ``controllers`` and ``sim``; none of them
imports it (``tests/test_layers.py``). Scripts that use it run as ``python -m scripts.NAME``
from the repository root.
"""

from experiments.examples import model_for_example

__all__ = ["model_for_example"]

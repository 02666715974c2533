"""acrkn-mpc: model predictive control on learned action-conditional Recurrent Kalman Networks.

This package is the one place that joins the layers ``learned_models``, ``controllers`` and
``sim`` (see ``docs/design.md``).
"""

__version__ = "0.1.0"

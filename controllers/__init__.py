"""Solvers and controllers that know nothing about neural networks."""

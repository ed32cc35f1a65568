"""Experiments that reproduce the paper's tables on simulated data."""

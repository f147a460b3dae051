"""Executors: the same nodes under simulated time (``sim``) or the wall clock."""

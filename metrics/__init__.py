"""Metrics (installed as ``vatools.metrics``): pure functions on arrays plus mergeable accumulators.

This package is a leaf: it imports numpy/scipy/shapely (torch only in the FID/FVD modules) and nothing
else of vatools, so its functions can be copied into or imported from any other project.
"""

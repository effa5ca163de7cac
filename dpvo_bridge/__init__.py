"""Video-action consistency (installed as ``vatools.dpvo_bridge``): trajectory alignment and visual odometry.

A leaf package like ``vatools.metrics``: numpy/scipy/OpenCV only, nothing else of vatools.
"""

"""3-D inspection of scored samples (optional extra ``vatools[viz3d]``: trimesh; open3d for ``--view``).

Never imported by the metrics or the runner; ``vatools inspect`` imports it on demand.
"""

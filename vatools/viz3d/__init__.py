"""3-D inspection of scored samples (extra ``vatools[mesh]``: trimesh; ``vatools[viz3d]`` adds open3d for ``--view``).

Never imported by the metrics or the runner; ``vatools inspect`` imports it on demand.
"""

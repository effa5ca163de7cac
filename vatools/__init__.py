"""vatools: score world-action models for autonomous driving.

Stable API: :func:`evaluate` and :func:`score` (return a :class:`~vatools.results.RunResult`), the data
model in :mod:`vatools.schema`, predictions I/O in :mod:`vatools.io`, plugins in :mod:`vatools.registry`,
and the metric leaves :mod:`vatools.metrics`, :mod:`vatools.dpvo_bridge`, :mod:`vatools.loaders`.
"""

__version__ = "0.1.0"

__all__ = ["__version__", "evaluate", "score"]


def evaluate(*args, **kwargs):
    """Run a model on a dataset and score it; see :func:`vatools.runner.evaluate`."""
    from .runner import evaluate as _evaluate

    return _evaluate(*args, **kwargs)


def score(*args, **kwargs):
    """Score a predictions file against a dataset; see :func:`vatools.runner.score`."""
    from .runner import score as _score

    return _score(*args, **kwargs)

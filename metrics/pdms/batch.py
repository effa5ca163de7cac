"""Batched PDMS: simulate every scene's reference and plan in one call, then score each scene.

A scene without a cached reference gets the PDM-Closed reference computed (:mod:`.reference`) and stored on it,
as NAVSIM's metric cache holds it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import MetricError
from .comfort import comfort_checks
from .reference import pdm_closed_reference
from .scene import DEFAULT_PROTOCOL, PDMScene, PDMSResult, load_pdms_protocol
from .scorer import prepare_scene, score_one
from .simulation import NUM_STATES, check_plan, interpolate_trajectory, simulate

#: scenes prepared and simulated together: large enough to amortise the batched simulation, small enough
#: that the prepared observations and area maps of one batch stay in a few tens of MB
BATCH = 256


def score_scenes(scenes: Sequence[PDMScene], plans: Sequence, *, protocol: str | dict = DEFAULT_PROTOCOL,
                 on_error: str = "raise", keep_states: bool = False) -> list[PDMSResult]:
    """PDMS of ``plans[i]`` (8 ego-frame poses) in ``scenes[i]``, simulated in batches of :data:`BATCH` scenes.

    ``on_error="raise"`` raises on bad input naming the scene token; ``"skip"`` returns an invalid result with
    the error message instead (NAVSIM's ``valid=False`` row). A scene without a reference gets the PDM-Closed
    reference computed and stored on it (``scene.reference``), as NAVSIM caches it.
    """
    if on_error not in ("raise", "skip"):
        raise MetricError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    if len(scenes) != len(plans):
        raise MetricError(f"{len(scenes)} scenes but {len(plans)} plans")
    proto = load_pdms_protocol(protocol) if isinstance(protocol, str) else protocol
    results: list[PDMSResult] = []
    for start in range(0, len(scenes), BATCH):
        results += _score_batch(scenes[start:start + BATCH], plans[start:start + BATCH], proto, on_error,
                                keep_states)
    return results


def _score_batch(scenes: Sequence, plans: Sequence, proto: dict, on_error: str,
                 keep_states: bool) -> list[PDMSResult]:
    scenes = [PDMScene.coerce(s) for s in scenes]
    results: list[PDMSResult | None] = [None] * len(scenes)
    prepared, refs, inits, agent_plans, where = [], [], [], [], []
    for i, (scene, plan) in enumerate(zip(scenes, plans, strict=True)):
        try:
            init, obs, area, line = prepare_scene(scene)
            poses = check_plan(plan, scene.token)
            ref = scene.reference
            if ref is None:
                ref = pdm_closed_reference(scene, protocol=proto, prepared=(init, obs, area, line))
                scene.reference = ref   # computed once per scene, as NAVSIM caches it
            ref = np.asarray(ref, np.float64)
            if ref.shape != (NUM_STATES, 11) or not np.isfinite(ref[:, :3]).all():
                raise MetricError(f"scene {scene.token!r}: reference must be finite (41, 11) states, "
                                 f"got {ref.shape}")
        except ValueError as exc:
            if on_error == "raise":
                raise
            results[i] = PDMSResult(token=scene.token, valid=False, error=str(exc))
            continue
        prepared.append((init, obs, area, line))
        refs.append(ref)
        inits.append(init)
        agent_plans.append(poses)
        where.append(i)
    if where:
        inits_a = np.stack(inits)
        agent_ref = interpolate_trajectory(inits_a, np.stack(agent_plans))
        sims = simulate(np.stack([np.stack(refs), agent_ref], 1), inits_a[:, None, :])   # (N, 2, 41, 11)
        checks = comfort_checks(sims, proto["dt_s"])                                        # (N, 2, 6)
        for j, i in enumerate(where):
            results[i] = score_one(scenes[i], sims[j], checks[j], prepared[j], proto, keep_states)
    done = [r for r in results if r is not None]
    assert len(done) == len(scenes)  # every scene has a result or an invalid one
    return done


def score_scene(scene: PDMScene, poses, *, protocol: str | dict = DEFAULT_PROTOCOL) -> PDMSResult:
    """PDMS of one 8-pose plan in one scene (raises on bad input, naming the token)."""
    return score_scenes([scene], [poses], protocol=protocol)[0]

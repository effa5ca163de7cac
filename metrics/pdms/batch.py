"""Batched PDMS: simulate every scene's reference and plan in one call, then score each scene.

A scene without a cached reference gets the PDM-Closed reference computed (:mod:`.reference`) and stored on it,
as NAVSIM's metric cache holds it.

NAVSIM v2 protocols also simulate the logged human plan of original scenes (the human filter), pad the
agent's states with the logged past (history comfort), and, once every scene is scored, inject the two-frame
extended comfort (EC) between each scene and its ``previous_token`` (:func:`inject_extended_comfort`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import MetricError
from .comfort import comfort_checks, extended_comfort
from .reference import pdm_closed_reference
from .scene import AGENT_FRAME_DT_S, DEFAULT_PROTOCOL, SCENE_TYPES, PDMScene, PDMSResult, epdms, load_pdms_protocol
from .scorer import history_states, prepare_scene, score_one
from .simulation import NUM_STATES, check_plan, interpolate_trajectory, relative_to_absolute, simulate

#: scenes prepared and simulated together: large enough to amortise the batched simulation, small enough
#: that the prepared observations and area maps of one batch stay in a few tens of MB
BATCH = 256


def score_scenes(scenes: Sequence[PDMScene], plans: Sequence, *, protocol: str | dict = DEFAULT_PROTOCOL,
                 on_error: str = "raise", keep_states: bool = False) -> list[PDMSResult]:
    """PDMS of ``plans[i]`` (8 ego-frame poses) in ``scenes[i]``, simulated in batches of :data:`BATCH` scenes.

    ``on_error="raise"`` raises on bad input naming the scene token; ``"skip"`` returns an invalid result with
    the error message instead (NAVSIM's ``valid=False`` row). A scene without a reference gets the PDM-Closed
    reference computed and stored on it (``scene.reference``), as NAVSIM caches it. v2 protocols return the
    EPDMS with EC injected (:func:`inject_extended_comfort`).
    """
    if on_error not in ("raise", "skip"):
        raise MetricError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    if len(scenes) != len(plans):
        raise MetricError(f"{len(scenes)} scenes but {len(plans)} plans")
    proto = load_pdms_protocol(protocol) if isinstance(protocol, str) else protocol
    v2 = proto.get("navsim_version", 1) == 2
    results: list[PDMSResult] = []
    for start in range(0, len(scenes), BATCH):
        # v2 keeps the agent's states until EC is injected (41 x 11 floats per scene)
        results += _score_batch(scenes[start:start + BATCH], plans[start:start + BATCH], proto, on_error,
                                keep_states or v2)
    if v2:
        previous = [s.previous_token if isinstance(s, PDMScene) else s.get("previous_token") for s in scenes]
        inject_extended_comfort(results, previous, proto)
        if not keep_states:
            for r in results:
                r.states = None
    return results


def _score_batch(scenes: Sequence, plans: Sequence, proto: dict, on_error: str,
                 keep_states: bool) -> list[PDMSResult]:
    scenes = [PDMScene.coerce(s) for s in scenes]
    v2 = proto.get("navsim_version", 1) == 2
    results: list[PDMSResult | None] = [None] * len(scenes)
    prepared, refs, inits, agent_plans, where, humans, pasts = [], [], [], [], [], [], []
    for i, (scene, plan) in enumerate(zip(scenes, plans, strict=True)):
        try:
            pre = prepare_scene(scene)
            init = pre[0]
            poses = check_plan(plan, scene.token)
            ref = scene.reference
            if ref is None:
                ref = pdm_closed_reference(scene, protocol=proto, prepared=pre)
                scene.reference = ref   # computed once per scene, as NAVSIM caches it
            ref = np.asarray(ref, np.float64)
            if ref.shape != (NUM_STATES, 11) or not np.isfinite(ref[:, :3]).all():
                raise MetricError(f"scene {scene.token!r}: reference must be finite (41, 11) states, "
                                 f"got {ref.shape}")
            human = past = None
            if v2:
                human, past = _v2_inputs(scene, proto)
        except ValueError as exc:
            if on_error == "raise":
                raise
            results[i] = PDMSResult(token=scene.token, valid=False, error=str(exc))
            continue
        prepared.append(pre)
        refs.append(ref)
        inits.append(init)
        agent_plans.append(poses)
        where.append(i)
        humans.append(human)
        pasts.append(past)
    if where:
        inits_a = np.stack(inits)
        agent_ref = interpolate_trajectory(inits_a, np.stack(agent_plans))
        sims = simulate(np.stack([np.stack(refs), agent_ref], 1), inits_a[:, None, :])   # (N, 2, 41, 11)
        checks = _history_checks(sims, pasts, proto) if v2 else comfort_checks(sims, proto["dt_s"])
        human_sims = _simulate_humans(inits_a, humans)
        for j, i in enumerate(where):
            result = score_one(scenes[i], sims[j], checks[j], prepared[j], proto, keep_states, human_sims[j])
            if v2:
                result.start_point = (float(inits_a[j, 0]), float(inits_a[j, 1]))
                end = relative_to_absolute(inits_a[j], agent_plans[j][-1:].astype(np.float64))[0]
                result.plan_endpoint = (float(end[0]), float(end[1]))
            results[i] = result
    done = [r for r in results if r is not None]
    assert len(done) == len(scenes)  # every scene has a result or an invalid one
    return done


def _v2_inputs(scene: PDMScene, proto: dict):
    """The checked human plan (None unless the human filter applies) and resampled past (None if absent)."""
    if scene.scene_type not in SCENE_TYPES:
        raise MetricError(f"scene {scene.token!r}: scene_type must be one of {SCENE_TYPES}, got {scene.scene_type!r}")
    human = None
    if proto["human_penalty_filter"] and scene.scene_type == "original" and scene.human_trajectory is not None:
        human = check_plan(scene.human_trajectory, scene.token)
    past = None if scene.human_past is None else history_states(scene.human_past, scene.token)
    return human, past


def _where_given(values: list, compute) -> list:
    """``compute(stacked values, rows)`` for the entries that are not None, None elsewhere (one batched call)."""
    out: list = [None] * len(values)
    rows = [j for j, v in enumerate(values) if v is not None]
    if rows:
        for j, r in zip(rows, compute(np.stack([values[j] for j in rows]), rows), strict=True):
            out[j] = r
    return out


def _history_checks(sims, pasts, proto) -> list:
    """Per scene, the v2 comfort checks ``(2, 6)`` of its states after the logged past, or None without one."""
    def checks(past, rows):                                                    # past (M, 14, 11)
        padded = np.concatenate([np.repeat(past[:, None], 2, axis=1), sims[rows]], axis=2)  # (M, 2, 55, 11)
        return comfort_checks(padded, proto["dt_s"], version=2)
    return _where_given(pasts, checks)


def _simulate_humans(inits, humans) -> list:
    """The simulated logged plans ``(41, 11)`` where the human filter applies, else None."""
    return _where_given(humans, lambda plans, rows: simulate(interpolate_trajectory(inits[rows], plans), inits[rows]))


def inject_extended_comfort(results: Sequence[PDMSResult], previous_tokens: Sequence[str | None],
                            protocol: dict) -> None:
    """Set EC and the final EPDMS of v2 results in place (NAVSIM's ``SceneAggregator`` + ``compute_final_scores``).

    A result whose previous frame (``previous_tokens[i]``, 0.5 s earlier) was scored validly gets
    EC = :func:`.comfort.extended_comfort` of their simulated states overlapping by 5 steps; the two-stage
    protocol gives the previous frame the same value (NAVSIM updates both rows of a pair). Others keep
    EC = NaN, so their score drops EC's weight (/14 instead of /16). Needs the results' ``states``.
    """
    by_token = {r.token: r for r in results if r.valid}
    shift = int(round(AGENT_FRAME_DT_S / protocol["dt_s"]))
    pairs: list[tuple[PDMSResult, PDMSResult]] = []
    for r, prev_token in zip(results, previous_tokens, strict=True):
        prev = by_token.get(prev_token) if r.valid and prev_token is not None else None
        if prev is not None:
            missing = next((x.token for x in (r, prev) if x.states is None), None)
            if missing is not None:
                raise MetricError(f"scene {missing!r}: extended comfort needs its simulated states "
                                  "(score_scenes(..., keep_states=True))")
            pairs.append((r, prev))
    if pairs:
        current = np.stack([np.asarray(c.states) for c, _ in pairs])
        previous = np.stack([np.asarray(p.states) for _, p in pairs])
        ok = extended_comfort(current, previous, shift, protocol["dt_s"])
        for (cur, prev), value in zip(pairs, ok.astype(float), strict=True):
            cur.two_frame_extended_comfort = float(value)
            if protocol.get("aggregation") == "two_stage" and np.isnan(prev.two_frame_extended_comfort):
                prev.two_frame_extended_comfort = float(value)
    for r in results:
        if r.valid:
            r.score = epdms(r.__dict__, protocol["weights"])


def score_scene(scene: PDMScene, poses, *, protocol: str | dict = DEFAULT_PROTOCOL) -> PDMSResult:
    """PDMS of one 8-pose plan in one scene (raises on bad input, naming the token)."""
    return score_scenes([scene], [poses], protocol=protocol)[0]

"""NAVSIM PDMS (v1) and EPDMS (v2) from plain arrays and polygons: no nuplan-devkit, no metric cache.

Per scene, the submitted plan (8 ego-frame poses at 0.5 s) and the PDM-Closed reference are interpolated to
10 Hz, tracked by the LQR + bicycle model (:mod:`.simulation`) and scored together (index 0 = reference,
1 = agent; only the agent is reported, the reference normalises ego progress):

    PDMS = NC * DAC * (5 EP + 5 TTC + 2 C) / 12

* NC  no at-fault collision {0, 0.5, 1}: ego box vs GT boxes at every step 0..40 (touching counts); the
  collision type (stopped ego / stopped track / rear / front / lateral) decides fault; 0.5 for static objects.
* DAC drivable-area compliance {0, 1}: all 4 corners inside some roadblock / intersection / carpark polygon
  at every step (strict interior).
* TTC {0, 1}: the ego box pushed 0, 0.3, 0.6, 0.9 s ahead at its speed vs GT boxes at those times.
* C   comfort {0, 1}: :func:`.comfort.comfort_checks`.
* EP  ego progress [0, 1]: box-centre progress along the route centerline, masked by NC * DAC, divided by the
  best of (reference, agent) when that exceeds the protocol threshold (5 m in v1.1, 0.1 m in v1.0).
* DDC driving-direction compliance (reported, weight 0 in v1).

NAVSIM v2 (protocols ``navsim_v2_one_stage`` and ``navsim_v2``, NAVSIM main) scores the same simulation with

    EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16

(traffic-light compliance, lane keeping, history comfort and two-frame extended comfort; EC dropped, /14, for
a frame without a scored predecessor), forgives the sub-scores the logged human fails too (the human filter,
recorded in ``PDMSResult.forgiven``) and aggregates one-stage (navtest: a mean over frames) or two-stage
(navhard: :func:`aggregate_two_stage`). See :mod:`.scorer` for each sub-score.

Modules, each importing only those before it: :mod:`.simulation` (interpolation, LQR + bicycle),
:mod:`.comfort`, :mod:`.scene` (inputs, protocol constants, GT interpolation, map polygons), :mod:`.scorer`
(sub-scores of simulated proposals), :mod:`.reference` (PDM-Closed), :mod:`.batch` (``score_scenes``),
:mod:`.aggregate` (across scenes) and :mod:`.navsim_csv` (NAVSIM's CSV files).
"""

from .aggregate import PDMSAccumulator, aggregate, aggregate_two_stage
from .batch import inject_extended_comfort, score_scene, score_scenes
from .comfort import COMFORT_CHECKS, comfort_checks, comfort_signals, extended_comfort, extended_comfort_rms
from .scene import (
                    AGENT_FRAME_DT_S,
                    AGENT_FRAMES,
                    AGENT_TYPES,
                    COLLISION_TYPES,
                    DEFAULT_PROTOCOL,
                    MAP_LAYERS,
                    OBJECT_TYPES,
                    OBSERVATION_STEPS,
                    PROTOCOLS,
                    RESULT_COLUMNS,
                    SCENE_TYPES,
                    V2_RESULT_COLUMNS,
                    AgentFrame,
                    AreaMap,
                    Observation,
                    PDMScene,
                    PDMSResult,
                    epdms,
                    interpolate_agents,
                    load_pdms_protocol,
                    result_columns,
)
from .scorer import aggregate_proposals, collision_type, history_states, prepare_scene, score_proposals
from .simulation import interpolate_trajectory, simulate

__all__ = ["AGENT_FRAMES", "AGENT_FRAME_DT_S", "AGENT_TYPES", "COLLISION_TYPES", "COMFORT_CHECKS",
           "DEFAULT_PROTOCOL", "MAP_LAYERS", "OBJECT_TYPES", "OBSERVATION_STEPS", "PROTOCOLS", "RESULT_COLUMNS",
           "SCENE_TYPES", "V2_RESULT_COLUMNS", "AgentFrame", "AreaMap", "Observation", "PDMSAccumulator",
           "PDMSResult", "PDMScene", "aggregate", "aggregate_proposals", "aggregate_two_stage", "collision_type",
           "comfort_checks", "comfort_signals", "epdms", "extended_comfort", "extended_comfort_rms",
           "history_states", "inject_extended_comfort", "interpolate_agents", "interpolate_trajectory",
           "load_pdms_protocol", "prepare_scene", "result_columns", "score_proposals", "score_scene",
           "score_scenes", "simulate"]

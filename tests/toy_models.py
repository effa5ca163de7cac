"""Small deterministic models for run-directory tests (importable in a subprocess)."""

from __future__ import annotations

import os
import signal

import numpy as np

from vatools.schema import Prediction, load_frame


class ToyVideoModel:
    """Constant velocity and a video of the current frame sliding left (one pixel column per frame).

    With ``VATOOLS_TEST_KILL_AT=k`` in the environment the process kills itself (SIGKILL, no clean-up) at its
    k-th ``predict`` call: a run that dies mid-way.
    """

    name, modes = "toy_video", ("trajectory", "video", "joint")
    calls = 0

    def predict(self, inputs, mode="trajectory"):
        ToyVideoModel.calls += 1
        if str(ToyVideoModel.calls) == os.environ.get("VATOOLS_TEST_KILL_AT"):
            os.kill(os.getpid(), signal.SIGKILL)
        out = []
        for x in inputs:
            t = x.trajectory_dt_s * np.arange(1, x.horizon + 1)
            traj = np.c_[t[:, None] * x.ego_velocity[None], np.zeros(x.horizon)]
            video = None
            if mode != "trajectory":
                frame = load_frame(x.history_frames[-1])
                video = np.stack([np.roll(frame, -k, axis=1) for k in range(1, 9)])
            out.append(Prediction(x.token, None if mode == "video" else traj, x.trajectory_dt_s, video=video,
                                  mode=mode))
        return out


def register() -> None:
    from vatools import registry

    registry.models.register("toy_video", ToyVideoModel, source="tests")

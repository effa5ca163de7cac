"""A toy model: the current velocity, decaying by ``decay`` per second (a cautious driver)."""

import numpy as np

from vatools.schema import Prediction


class DampedVelocityModel:
    name = "my_wam"
    modes = ("trajectory",)

    def __init__(self, decay: float = 0.1):
        self.decay = decay

    def predict(self, samples, mode="trajectory"):
        out = []
        for s in samples:
            t = s.trajectory_dt_s * np.arange(1, s.horizon + 1)
            # distance travelled with speed v * exp(-decay * t): v (1 - exp(-decay t)) / decay
            dist = (1 - np.exp(-self.decay * t)) / self.decay
            traj = np.zeros((s.horizon, 3))
            traj[:, :2] = dist[:, None] * s.ego_velocity
            out.append(Prediction(token=s.token, trajectory=traj, dt_s=s.trajectory_dt_s, mode=mode))
        return out

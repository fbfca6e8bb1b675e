"""Running an exported policy without JAX: numpy (and onnxruntime for .onnx files) only.

`python export.py RUN_DIR --format npz` (or onnx) writes the deterministic policy with its
observation normaliser and action scaling. Then, on the robot:

    controller = Controller.load("policy.npz")      # or "policy.onnx"
    controller.reset(goal_xy=(2.0, 1.5))            # world frame, metres
    v, omega = controller.act(scan, pose=(x, y, yaw), twist=(v_meas, omega_meas))

Nothing here imports jax; tests/test_deploy.py checks it in a process without it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np

OBS_CLIP = 10.0
"""Normalised observations are clipped to [-10, 10], as in training (normalizer.py)."""

ACTIVATIONS = {
    "relu": lambda x: np.maximum(x, 0.0),
    "swish": lambda x: x / (1.0 + np.exp(-x)),
    "tanh": np.tanh,
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
}


@dataclasses.dataclass(frozen=True)
class ExportedPolicy:
    """Plain weights of a deterministic policy: observation (obs_size,) or (n, obs_size) in,
    (linear m/s, angular rad/s) out. `meta` holds what the observation needs (beams, frames,
    lidar range, speeds, control period) and where the policy came from."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str
    head: str
    """"tanh": tanh of the last layer's first two outputs (SAC family, PPO: the mean);
    "argmax": the row of `actions` with the largest Q-value (Q-learning)."""
    actions: np.ndarray | None
    obs_mean: np.ndarray | None
    obs_std: np.ndarray | None
    meta: dict

    def normalised_action(self, obs: np.ndarray) -> np.ndarray:
        """Wheel commands in [-1, 1] (linear, angular), as the env takes them."""
        x = np.asarray(obs, np.float32)
        if self.obs_mean is not None:
            x = np.clip((x - self.obs_mean) / self.obs_std, -OBS_CLIP, OBS_CLIP)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = x @ w + b
            if i < last:
                x = ACTIVATIONS[self.activation](x)
        if self.head == "argmax":
            return self.actions[np.argmax(x, axis=-1)]
        return np.tanh(x[..., :2])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.normalised_action(obs) * np.float32(self.meta["max_speeds"])

    def save(self, path: str | pathlib.Path) -> None:
        arrays = {f"w{i}": w for i, w in enumerate(self.weights)}
        arrays.update({f"b{i}": b for i, b in enumerate(self.biases)})
        if self.actions is not None:
            arrays["actions"] = self.actions
        if self.obs_mean is not None:
            arrays.update(obs_mean=self.obs_mean, obs_std=self.obs_std)
        info = {"activation": self.activation, "head": self.head, **self.meta}
        with open(path, "wb") as f:  # np.savez would append .npz to a name without it
            np.savez(f, meta=np.array(json.dumps(info)), **arrays)

    @classmethod
    def load(cls, path: str | pathlib.Path) -> ExportedPolicy:
        try:
            with np.load(path, allow_pickle=False) as f:
                info = json.loads(str(f["meta"]))
                layers = sum(1 for k in f.files if k.startswith("w"))
                return cls(
                    weights=tuple(f[f"w{i}"] for i in range(layers)),
                    biases=tuple(f[f"b{i}"] for i in range(layers)),
                    activation=info.pop("activation"),
                    head=info.pop("head"),
                    actions=f["actions"] if "actions" in f.files else None,
                    obs_mean=f["obs_mean"] if "obs_mean" in f.files else None,
                    obs_std=f["obs_std"] if "obs_std" in f.files else None,
                    meta=info,
                )
        except (OSError, KeyError, ValueError) as err:
            raise ValueError(f"{path} is not a policy written by export.py ({err})") from None


class OnnxPolicy:
    """An exported .onnx policy through onnxruntime; the same call as ExportedPolicy."""

    def __init__(self, path: str | pathlib.Path):
        import onnxruntime

        self.session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        props = self.session.get_modelmeta().custom_metadata_map
        self.meta = json.loads(props["adasac_jax"])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        batch = obs[None] if obs.ndim == 1 else obs
        (out,) = self.session.run(None, {"obs": batch})
        return out[0] if obs.ndim == 1 else out


def load(path: str | pathlib.Path):
    """An exported policy (.npz or .onnx) by its file's suffix."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"no exported policy at {path}")
    if path.suffix == ".onnx":
        return OnnxPolicy(path)
    return ExportedPolicy.load(path)


class Controller:
    """The trained policy as a robot controller: raw lidar ranges, odometry pose and measured
    twist in, (linear m/s, angular rad/s) out, at the control period the policy was trained at
    (`control_dt`, 0.1 s by default). It builds the observation the policy was trained on
    (docs/deploy.md): the scan resampled to the policy's beams and divided by the lidar range,
    the goal's distance and bearing in the robot frame, the measured speeds, the previous
    command and the earlier scans."""

    def __init__(self, policy):
        self.policy = policy
        meta = policy.meta
        self.beams = int(meta["num_lidar_beams"])
        self.frames = int(meta["lidar_frames"])
        self.lidar_range = float(meta["lidar_range"])
        self.max_speeds = np.asarray(meta["max_speeds"], np.float64)
        self.control_dt = float(meta["control_dt"])
        self.goal = None
        self.scans: list[np.ndarray] = []
        """The earlier scans the observation carries (newest first, as fractions of the range)."""
        self.prev_action = np.zeros(2)
        self.observation: np.ndarray | None = None
        """The last observation given to the policy (for logging and tests)."""

    @classmethod
    def load(cls, path: str | pathlib.Path) -> Controller:
        return cls(load(path))

    def reset(self, goal_xy) -> None:
        """Starts an episode toward `goal_xy` (x, y) in the odometry's world frame."""
        goal = _vector(goal_xy, 2, "goal_xy")
        self.goal = goal
        self.scans = []
        self.prev_action = np.zeros(2)

    def act(self, scan, pose, twist, angle_min: float = 0.0,
            angle_increment: float | None = None) -> tuple[float, float]:  # fmt: skip
        """(linear m/s, angular rad/s) for one control step.

        scan: ranges in metres of a 2-D lidar, beam i at angle_min + i * angle_increment
        (radians, counter-clockwise from the robot's heading; default increment: a full turn
        over the beams); inf, NaN, 0 and negative readings count as no return (max range).
        pose: (x, y, yaw) from odometry; twist: measured (linear m/s, angular rad/s)."""
        if self.goal is None:
            raise ValueError("call reset(goal_xy) before act()")
        ranges = self.resample(scan, angle_min, angle_increment) / self.lidar_range
        x, y, yaw = _vector(pose, 3, "pose")
        speed, yaw_rate = _vector(twist, 2, "twist")
        if not self.scans:  # no earlier scans yet: the first stands for them, as in training
            self.scans = [ranges] * (self.frames - 1)
        dx, dy = self.goal - (x, y)
        bearing = math.atan2(dy, dx) - yaw
        state = [math.hypot(dx, dy) / self.lidar_range, math.sin(bearing), math.cos(bearing),
                 speed / self.max_speeds[0], yaw_rate / self.max_speeds[1]]  # fmt: skip
        obs = np.concatenate([ranges, state, self.prev_action, *self.scans])
        self.observation = obs.astype(np.float32)
        command = np.asarray(self.policy(self.observation), np.float64)
        self.prev_action = np.clip(command / self.max_speeds, -1.0, 1.0)
        self.scans = [ranges, *self.scans][: self.frames - 1]
        return float(command[0]), float(command[1])

    def resample(self, scan, angle_min: float = 0.0, angle_increment: float | None = None):
        """The policy's beams (k * 2 pi / beams from the heading) from a scan of any beam
        count and offset: each takes the nearest raw beam; no return reads the max range."""
        ranges = np.asarray(scan, np.float64) if _numeric(scan) else None
        if ranges is None or ranges.ndim != 1 or ranges.size == 0:
            raise ValueError(f"scan must be a non-empty 1-D array of ranges, got {scan!r:.80}")
        ranges = np.where(np.isfinite(ranges) & (ranges > 0), ranges, self.lidar_range)
        ranges = np.minimum(ranges, self.lidar_range)
        step = 2 * math.pi / ranges.size if angle_increment is None else angle_increment
        if not (math.isfinite(angle_min) and math.isfinite(step) and step != 0):
            raise ValueError(f"angle_min and angle_increment must be finite, got "
                             f"{angle_min}, {angle_increment}")  # fmt: skip
        wanted = np.arange(self.beams) * 2 * math.pi / self.beams
        index = np.rint(((wanted - angle_min) % (2 * math.pi)) / step).astype(int) % ranges.size
        return ranges[index]


def _numeric(value) -> bool:
    try:
        return np.asarray(value).dtype.kind in "iuf"
    except (TypeError, ValueError):
        return False


def _vector(value, size: int, name: str) -> np.ndarray:
    array = np.asarray(value, np.float64) if _numeric(value) else None
    if array is None or array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be {size} finite numbers, got {value!r}")
    return array

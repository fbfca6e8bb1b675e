"""A run's deterministic policy as plain weights (.npz, read by adasac_jax.deploy) or ONNX.

Both hold the observation normaliser, the network and the action scaling: raw observation
in, (linear m/s, angular rad/s) out. The ONNX graph is built with the `onnx` helper API
(MatMul, Add, the activation, Tanh or ArgMax + Gather), so any runtime that reads opset 17
runs it.
"""

from __future__ import annotations

import json
import pathlib

import jax
import numpy as np

import adasac_jax
from adasac_jax.algorithms import family
from adasac_jax.api import Policy
from adasac_jax.deploy import OBS_CLIP, ExportedPolicy

FORMATS = ("npz", "onnx")
OPSET = 17


def exported_policy(policy: Policy) -> ExportedPolicy:
    """The deterministic policy of `policy` (any algorithm) as plain float32 weights."""
    params = jax.device_get(policy.params)
    net = params.actor["params"]
    torso = net["MLP_0"]
    layers = [torso[f"Dense_{i}"] for i in range(len(torso))]
    if family(policy.algo) == "qlearning":
        head, actions = "argmax", np.asarray(policy.make_env().discrete_actions, np.float32)
    else:  # the Gaussian's mean head; its log-std head (Dense_1) plays no part
        head, actions = "tanh", None
        layers.append(net["Dense_0"])
    stats = params.obs_stats if policy.config["normalize_obs"] else None
    scene = policy.scene()
    meta = {
        "algo": policy.algo,
        "run": str(policy.run_dir),
        "version": adasac_jax.__version__,
        "num_lidar_beams": scene.num_lidar_beams,
        "lidar_frames": scene.lidar_frames,
        "lidar_range": scene.lidar_range,
        "control_dt": scene.control_dt,
        "max_speeds": [scene.robot.max_linear_speed, scene.robot.max_angular_speed],
        "obs_size": policy.make_env().observation_size,
        "sim2real": {
            k: list(v) if isinstance(v, tuple) else v for k, v in scene.sim2real_settings.items()
        },  # fmt: skip
    }
    return ExportedPolicy(
        weights=tuple(np.asarray(layer["kernel"], np.float32) for layer in layers),
        biases=tuple(np.asarray(layer["bias"], np.float32) for layer in layers),
        activation=policy.config["activation"],
        head=head,
        actions=actions,
        obs_mean=None if stats is None else np.asarray(stats.mean, np.float32),
        obs_std=None if stats is None else np.sqrt(np.asarray(stats.var, np.float32) + 1e-8),
        meta=meta,
    )


def onnx_model(exported: ExportedPolicy):
    """The ONNX model of an exported policy: input "obs" (n, obs_size) float32, output
    "command" (n, 2): linear m/s, angular rad/s. The metadata key "adasac_jax" holds
    `exported.meta` as JSON."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits = [], []

    def const(name, value):
        inits.append(numpy_helper.from_array(np.asarray(value), name))
        return name

    x = "obs"
    if exported.obs_mean is not None:
        nodes += [
            helper.make_node("Sub", [x, const("obs_mean", exported.obs_mean)], ["centred"]),
            helper.make_node("Div", ["centred", const("obs_std", exported.obs_std)], ["scaled"]),
            helper.make_node("Clip", ["scaled", const("lo", np.float32(-OBS_CLIP)),
                                      const("hi", np.float32(OBS_CLIP))], ["normalised"]),
        ]  # fmt: skip
        x = "normalised"
    last = len(exported.weights) - 1
    for i, (w, b) in enumerate(zip(exported.weights, exported.biases, strict=True)):
        nodes += [
            helper.make_node("MatMul", [x, const(f"w{i}", w)], [f"mm{i}"]),
            helper.make_node("Add", [f"mm{i}", const(f"b{i}", b)], [f"z{i}"]),
        ]
        x = f"z{i}"
        if i < last:
            nodes += _activation(exported.activation, x, f"h{i}")
            x = f"h{i}"
    if exported.head == "argmax":
        nodes += [
            helper.make_node("ArgMax", [x], ["best"], axis=-1, keepdims=0),
            helper.make_node("Gather", [const("actions", exported.actions), "best"], ["action"]),
        ]
    else:
        nodes += [
            helper.make_node("Slice", [x, const("s0", np.array([0])), const("s2", np.array([2])),
                                       const("axis", np.array([-1]))], ["mean"]),
            helper.make_node("Tanh", ["mean"], ["action"]),
        ]  # fmt: skip
    speeds = np.asarray(exported.meta["max_speeds"], np.float32)
    nodes.append(helper.make_node("Mul", ["action", const("max_speeds", speeds)], ["command"]))
    obs_size = exported.weights[0].shape[0]
    graph = helper.make_graph(
        nodes, f"adasac_jax_{exported.meta['algo']}",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["n", obs_size])],
        [helper.make_tensor_value_info("command", TensorProto.FLOAT, ["n", 2])],
        inits,
    )  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8  # readable by onnxruntime 1.14 and later
    helper.set_model_props(model, {"adasac_jax": json.dumps(exported.meta)})
    onnx.checker.check_model(model)
    return model


def _activation(name: str, x: str, out: str) -> list:
    from onnx import helper

    if name == "relu":
        return [helper.make_node("Relu", [x], [out])]
    if name == "tanh":
        return [helper.make_node("Tanh", [x], [out])]
    if name == "elu":
        return [helper.make_node("Elu", [x], [out], alpha=1.0)]
    if name == "swish":  # x * sigmoid(x)
        return [helper.make_node("Sigmoid", [x], [f"{out}_sig"]),
                helper.make_node("Mul", [x, f"{out}_sig"], [out])]  # fmt: skip
    raise ValueError(f"no ONNX form of activation {name!r}")


def export(policy: Policy, path: str | pathlib.Path, fmt: str) -> pathlib.Path:
    """Writes `policy` to `path` in format `fmt` ("npz" or "onnx"); returns the path."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    path = pathlib.Path(path)
    exported = exported_policy(policy)
    tmp = path.with_name(path.name + ".tmp")
    if fmt == "npz":
        exported.save(tmp)
    else:
        tmp.write_bytes(onnx_model(exported).SerializeToString())
    tmp.replace(path)
    return path


def max_speeds(policy: Policy) -> tuple[float, float]:
    """(m/s, rad/s) that the commands in [-1, 1] scale to."""
    robot = policy.scene().robot
    return robot.max_linear_speed, robot.max_angular_speed


def sample_observations(policy: Policy, n: int, seed: int = 0) -> np.ndarray:
    """`n` synthetic observations spanning what the env produces (scans in [0, 1] of the
    range, the goal up to twice the range away at any bearing, speeds and previous commands
    in [-1, 1]): a quick parity check of an exported file; tests also use recorded ones."""
    scene = policy.scene()
    rng = np.random.default_rng(seed)
    beams, frames = scene.num_lidar_beams, scene.lidar_frames
    bearing = rng.uniform(-np.pi, np.pi, n)
    parts = [
        rng.uniform(0, 1, (n, beams)),
        rng.uniform(0, 2, (n, 1)),
        np.sin(bearing)[:, None],
        np.cos(bearing)[:, None],
        rng.uniform(-1, 1, (n, 4)),
        rng.uniform(0, 1, (n, beams * (frames - 1))),
    ]
    return np.concatenate(parts, axis=1).astype(np.float32)

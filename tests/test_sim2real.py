"""Sim-to-real settings of the env (envs.SceneConfig, docs/sim2real.md): each changes what the
policy observes or how its commands act, as documented, and off it changes nothing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

import envs

BEAMS = 16
N = 64  # envs per batch: enough draws to check rates and spreads


def rollout(env, steps, seed=0):
    """States of N envs (no auto-reset) under random actions: (states, actions)."""
    actions = jax.random.uniform(jax.random.PRNGKey(seed + 1), (steps, N, 2), minval=-1.0)

    def run():
        first = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(seed), N))

        def step(state, action):
            state = jax.vmap(env.step)(state, action)
            return state, state

        _, states = jax.lax.scan(step, first, actions)
        return first, states

    first, states = jax.jit(run)()
    return first, states, actions


@pytest.fixture(scope="module")
def sensor_env():
    return envs.make("dynamic", num_lidar_beams=BEAMS, lidar_dropout=0.3, lidar_angle_offset=0.2)


@pytest.fixture(scope="module")
def actuation_env():
    return envs.make(
        "dynamic", num_lidar_beams=BEAMS, action_latency=2, wheel_noise_std=0.1,
        friction_range=(0.2, 1.5), mass_range=(0.5, 2.0),
    )  # fmt: skip


@pytest.fixture(scope="module")
def actuation_rollout(actuation_env):
    return rollout(actuation_env, 8)


def test_off_by_default_and_the_mix_is_valid():
    cfg = envs.default_config("dynamic")
    assert cfg.sim2real_settings == {} and not cfg.randomizes_physics
    mixed = envs.with_settings(cfg, envs.SIM2REAL).validate()
    assert mixed.sim2real_settings == envs.SIM2REAL
    assert set(envs.SIM2REAL) <= set(envs.SIM2REAL_FIELDS)
    plain = envs.make("dynamic", num_lidar_beams=BEAMS)
    state = jax.eval_shape(plain.reset, jax.random.PRNGKey(0))
    for key in ("lidar_offset", "physics_scale", "action_queue"):
        assert key not in state.info  # the default program carries nothing more


def test_dropout_and_angle_offset_change_the_scan_as_documented(sensor_env):
    """A beam reads either the max range (dropped, about 30% of them) or the noise-free range
    cast at its nominal angle plus the episode's offset, one offset per episode in +-0.2."""
    first, states, _ = rollout(sensor_env, 6)
    offset = np.asarray(first.info["lidar_offset"])
    assert np.all(np.abs(offset) <= 0.2) and np.std(offset) > 0.05
    np.testing.assert_array_equal(np.asarray(states.info["lidar_offset"][-1]), offset)

    def cast(state):
        """The noise-free scan at the episode's offset, and at the nominal angles."""
        data, xy = state.pipeline_state, state.info["obstacle_xy"]
        return sensor_env.lidar(data, xy, state.info["lidar_offset"]), sensor_env.lidar(data, xy)

    last = jax.tree.map(lambda x: x[-1], states)
    exact, nominal = (np.asarray(r) / sensor_env.cfg.lidar_range
                      for r in jax.jit(jax.vmap(cast))(last))  # fmt: skip
    seen = np.asarray(last.obs[:, :BEAMS])
    dropped = seen == 1.0
    np.testing.assert_allclose(seen[~dropped], exact[~dropped], atol=1e-6)
    all_scans = np.asarray(states.obs[:, :, :BEAMS])
    assert 0.22 < np.mean(all_scans == 1.0) - np.mean(exact == 1.0) < 0.38
    assert np.abs(nominal - exact).max() > 0.01  # the offset moves the beams


def test_latency_and_wheel_noise_act_on_the_command(actuation_env, actuation_rollout):
    """The wheels get the action of two steps before (a stop for the first two), plus
    Gaussian noise of 0.1 x the top wheel speed; the observation keeps the policy's action."""
    _, states, actions = actuation_rollout
    ctrl = np.asarray(states.pipeline_state.ctrl)  # (steps, N, 2)
    actions = np.asarray(actions)
    speeds = jax.vmap(jax.vmap(actuation_env.wheel_speeds))
    delayed = np.concatenate([np.zeros((2, N, 2)), np.asarray(speeds(actions))[:-2]])
    noise = ctrl - delayed
    top = actuation_env.cfg.robot.max_linear_speed / actuation_env.cfg.robot.wheel_radius
    limit = 14.0  # the actuators' ctrlrange; a command past it is clipped by MuJoCo, not here
    inside = np.abs(ctrl) < limit
    assert 0.08 * top < np.std(noise[inside]) < 0.12 * top
    assert abs(np.mean(noise[inside])) < 0.02 * top
    np.testing.assert_allclose(np.asarray(states.obs[:, :, -2:]), actions, atol=1e-6)


def test_friction_and_mass_are_drawn_per_episode_and_reach_the_physics(
    actuation_env, actuation_rollout
):
    first, states, _ = actuation_rollout
    scale = np.asarray(first.info["physics_scale"])
    assert np.all((scale[:, 0] >= 0.2) & (scale[:, 0] <= 1.5))
    assert np.all((scale[:, 1] >= 0.5) & (scale[:, 1] <= 2.0))
    assert np.std(scale[:, 0]) > 0.2 and np.std(scale[:, 1]) > 0.2
    np.testing.assert_array_equal(np.asarray(states.info["physics_scale"][-1]), scale)

    env = actuation_env
    base = env.mjx_model
    model = env._episode_model(jnp.array([0.5, 2.0]))
    body = env.ids.chassis_body
    wheels = env._floor_contact_geoms
    np.testing.assert_allclose(model.geom_friction[wheels, 0], 0.5 * base.geom_friction[wheels, 0])
    np.testing.assert_allclose(model.body_mass[body], 2.0 * base.body_mass[body], rtol=1e-6)
    np.testing.assert_allclose(model.body_inertia[body], 2.0 * base.body_inertia[body])

    def travelled(friction):
        """Distance a robot driven full speed ahead covers in 1 s with the wheels' friction
        scaled by `friction` (the physics of a step, without the rest of the env)."""
        m = env._episode_model(jnp.array([friction, 1.0]))
        state = env.reset(jax.random.PRNGKey(3))
        data = state.pipeline_state.replace(ctrl=env.wheel_speeds(jnp.array([1.0, 0.0])))
        start = env.robot_pose(data)[0]
        data = jax.lax.fori_loop(0, 40, lambda _, d: mjx.step(m, d), data)
        return jnp.linalg.norm(env.robot_pose(data)[0] - start)

    far, near = jax.jit(jax.vmap(travelled))(jnp.array([1.0, 0.01]))
    assert far > 0.15 and near < 0.5 * far  # wheels that slip push the robot less far


@pytest.mark.parametrize(
    "pairs, message",
    [
        (["lidar_drop=0.1"], "unknown setting 'lidar_drop=0.1'"),
        (["lidar_dropout"], "unknown setting 'lidar_dropout'"),
        (["lidar_dropout=a lot"], "lidar_dropout must be float, got 'a lot'"),
        (["action_latency=1.5"], "action_latency must be int, got '1.5'"),
        (["friction_range=0.5"], "friction_range must be LOW,HIGH, got '0.5'"),
        (["wheel_noise_std=nan"], "wheel_noise_std must be float, got 'nan'"),
    ],
)
def test_bad_settings_are_refused_naming_them(pairs, message):
    with pytest.raises(ValueError, match=message):
        envs.parse_settings(pairs)


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"lidar_dropout": 1.0}, r"lidar_dropout must be in \[0, 1\), got 1.0"),
        ({"lidar_angle_offset": -0.1}, "lidar_angle_offset must be in"),
        ({"action_latency": 11}, "action_latency must be a whole number"),
        ({"wheel_noise_std": -1.0}, "wheel_noise_std must be non-negative"),
        ({"friction_range": (1.2, 0.8)}, "friction_range must be"),
        ({"mass_range": (0.0, 1.0)}, "mass_range must be"),
    ],
)
def test_out_of_range_settings_are_refused_naming_them(settings, message):
    with pytest.raises(ValueError, match=message):
        envs.with_settings(envs.default_config("dynamic"), settings).validate()


def test_parsed_settings_apply():
    settings = envs.parse_settings(["lidar-dropout=0.1", "action_latency=2", "mass_range=0.8,1.2"])
    assert settings == {"lidar_dropout": 0.1, "action_latency": 2, "mass_range": (0.8, 1.2)}
    cfg = envs.with_settings(envs.default_config("dense"), settings).validate()
    assert cfg.sim2real_settings == settings and cfg.randomizes_physics

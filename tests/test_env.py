"""The MJX navigation env: physics, lidar, kinematics, events, resets, contract, bad input."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs
from envs.layout import Layout, passage_width, sample_layout
from envs.nav_env import LIDAR_GEOMGROUP
from envs.scene import build_model


def make_layout(cfg, start=(0.0, 0.0), yaw=0.0, goal=(1.5, 1.5), obstacles=None):
    """A hand-built layout; obstacles not given are parked out of the arena."""
    n = cfg.num_obstacles
    xy = np.stack(
        [cfg.arena_half_size + 1.0 + np.arange(n), np.full(n, cfg.arena_half_size + 1)], -1
    )
    for i, pos in (obstacles or {}).items():
        xy[i] = pos
    return Layout(
        start_xy=jnp.array(start, jnp.float32),
        start_yaw=jnp.array(yaw, jnp.float32),
        goal_xy=jnp.array(goal, jnp.float32),
        obstacle_xy=jnp.asarray(xy, jnp.float32).reshape(n, 2),
        obstacle_vel=jnp.zeros((n, 2)),
        parked=jnp.array(0),
    )


@pytest.fixture(scope="module")
def env():
    return envs.make("static", episode_length=40)


@pytest.fixture(scope="module")
def jit_step(env):
    return jax.jit(env.step)


@pytest.fixture(scope="module")
def jit_reset_to(env):
    return jax.jit(env.reset_to)


def drive(env, jit_step, state, action, steps):
    states = [state]
    for _ in range(steps):
        states.append(jit_step(states[-1], jnp.asarray(action, jnp.float32)))
    return states


def test_physics_matches_c_mujoco(env):
    """mjx.step follows mj_step on the same model and state within 1e-3 over 40 steps."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[2] = 0.033
    d.ctrl[:] = [5.0, 3.0]
    mx = env.mjx_model
    dx = mjx.put_data(m, d)
    step = jax.jit(mjx.step)
    for _ in range(40):
        mujoco.mj_step(m, d)
        dx = step(mx, dx)
    np.testing.assert_allclose(np.asarray(dx.qpos), d.qpos, atol=1e-3)
    np.testing.assert_allclose(np.asarray(dx.qvel), d.qvel, atol=1e-2)
    assert d.qpos[0] > 0.1  # it really drove


def test_lidar_matches_mj_ray_and_geometry(env, jit_reset_to):
    cfg = env.cfg
    layout = make_layout(
        cfg, start=(-0.5, 0.3), yaw=0.0, obstacles={0: (0.5, 0.3), 1: (-0.5, -1.0)}
    )
    state = jit_reset_to(jax.random.key(0), layout)
    ranges = np.asarray(env.lidar(state.pipeline_state, state.info["obstacle_xy"]))
    scan = state.obs[: cfg.num_lidar_beams] * cfg.lidar_range
    np.testing.assert_allclose(scan, ranges, atol=1e-5)

    # C MuJoCo's rays in the whole scene (robot, floor, walls, obstacles, goal marker)
    m = env.scene_model
    d = env.scene_data(state)
    origin = d.site_xpos[env.scene_ids.lidar_site].copy()
    rot = d.site_xmat[env.scene_ids.lidar_site].reshape(3, 3)
    group = np.array(LIDAR_GEOMGROUP, np.uint8)
    expected = []
    for a in np.arange(cfg.num_lidar_beams) * 2 * np.pi / cfg.num_lidar_beams:
        vec = rot @ np.array([np.cos(a), np.sin(a), 0.0])
        dist = mujoco.mj_ray(m, d, origin, vec, group, 1, -1, np.zeros(1, np.int32))
        expected.append(cfg.lidar_range if dist < 0 else min(dist, cfg.lidar_range))
    np.testing.assert_allclose(ranges, expected, atol=1e-4)

    # Analytic: beam 0 looks along +x at pillar 0, beam N/4 along +y at the wall y = h, beam
    # 3N/4 along -y at pillar 1.
    n = cfg.num_lidar_beams
    lidar_x, lidar_y = origin[0], origin[1]
    assert ranges[0] == pytest.approx(0.5 - lidar_x - cfg.pillar_radius, abs=1e-3)
    assert ranges[n // 4] == pytest.approx(cfg.arena_half_size - lidar_y, abs=1e-3)
    # pillar 1 sits 0.032 m to the side of that beam (the lidar is behind the axle): a chord
    offset = -0.5 - lidar_x
    chord = np.sqrt(cfg.pillar_radius**2 - offset**2)
    assert ranges[3 * n // 4] == pytest.approx(lidar_y + 1.0 - chord, abs=1e-3)
    # the beam toward -x sees the wall behind, not the robot itself
    assert ranges[n // 2] == pytest.approx(lidar_x + cfg.arena_half_size, abs=1e-3)


def test_forward_and_turn_in_place(env, jit_step, jit_reset_to):
    cfg = env.cfg
    yaw = 0.7
    state = jit_reset_to(jax.random.key(1), make_layout(cfg, start=(-1.0, -1.0), yaw=yaw))
    states = drive(env, jit_step, state, [1.0, 0.0], 15)
    start, end = (np.asarray(env.robot_pose(s.pipeline_state)[0]) for s in (states[5], states[15]))
    delta = end - start
    speed = np.linalg.norm(delta) / (10 * cfg.control_dt)
    # equal wheel speeds: along the heading at the commanded 0.22 m/s (within 3 %)
    assert speed == pytest.approx(cfg.robot.max_linear_speed, rel=0.03)
    assert np.arctan2(delta[1], delta[0]) == pytest.approx(yaw, abs=0.02)

    state = jit_reset_to(jax.random.key(2), make_layout(cfg, start=(0.0, 0.0), yaw=0.0))
    states = drive(env, jit_step, state, [0.0, 1.0], 10)
    xy0, _ = env.robot_pose(states[0].pipeline_state)
    xy, _ = env.robot_pose(states[10].pipeline_state)
    yaw_rates = [float(s.pipeline_state.qvel[5]) for s in states[5:]]
    # opposite wheel speeds: a turn in place at the commanded 2.84 rad/s (within 3 %)
    assert np.mean(yaw_rates) == pytest.approx(cfg.robot.max_angular_speed, rel=0.03)
    assert np.linalg.norm(np.asarray(xy - xy0)) < 0.01


def test_plot_episodes_draws_path_goal_and_pillars_without_opengl(env, jit_step, jit_reset_to,
                                                                  tmp_path):  # fmt: skip
    import imageio.v3 as iio

    from envs import render

    layout = make_layout(env.cfg, start=(-1.0, -1.0), obstacles={0: (0.5, 0.3), 1: (-0.5, 1.0)})
    states = drive(env, jit_step, jit_reset_to(jax.random.key(1), layout), [1.0, 0.3], 20)
    path = render.plot_episodes(env, [states, states[:8]], tmp_path / "episodes.png", "a test")
    image = iio.imread(path)[..., :3].astype(int)
    green = (image[..., 1] > 120) & (image[..., 0] < 150) & (image[..., 2] < 150)
    red = (image[..., 0] > 150) & (image[..., 1] < 100) & (image[..., 2] < 100)
    assert green.sum() > 50 and red.sum() > 50  # the goal and the pillars
    assert (image.sum(-1) < 60).sum() > 100  # the black path, arrows and walls


def test_pillar_collision_terminates(env, jit_step, jit_reset_to):
    cfg = env.cfg
    layout = make_layout(cfg, start=(0.0, 0.0), goal=(-1.5, -1.5), obstacles={0: (0.6, 0.0)})
    states = drive(env, jit_step, jit_reset_to(jax.random.key(3), layout), [1.0, 0.0], 30)
    ends = [i for i, s in enumerate(states) if bool(s.done)]
    assert ends, "never collided"
    hit = states[ends[0]]
    assert bool(hit.terminated) and not bool(hit.truncated)
    assert float(hit.metrics["collision"]) == 1.0 and float(hit.metrics["success"]) == 0.0
    # it hit when the gap closed: the chassis sphere is 0.032 m behind the axle, so the gap is
    # 0.6 + 0.032 - 0.09 - 0.12 = 0.422 m, about 20 steps at 0.0216 m per step
    assert 18 <= ends[0] <= 23
    assert float(hit.metrics["reward/collision"]) == 1.0
    assert float(hit.reward) < -cfg.reward.collision_penalty + 2


def test_wall_collision_terminates(env, jit_step, jit_reset_to):
    cfg = env.cfg
    layout = make_layout(cfg, start=(1.5, 0.0), goal=(-1.5, 0.0))
    states = drive(env, jit_step, jit_reset_to(jax.random.key(4), layout), [1.0, 0.0], 30)
    ends = [i for i, s in enumerate(states) if bool(s.done)]
    assert ends and float(states[ends[0]].metrics["collision"]) == 1.0


def test_physics_steps_the_robot_alone_like_the_whole_scene(env, jit_step, jit_reset_to):
    """With obstacle contacts off the env steps a model of the robot on the floor alone (walls
    and obstacles live outside the physics); the whole scene's model, stepped from the same
    state with the same wheel commands, moves the robot the same way."""
    cfg = env.cfg
    assert (env.mj_model.nbody, env.mj_model.nmocap) == (4, 0)  # world, chassis, two wheels
    assert env.scene_model.nbody == 4 + cfg.num_obstacles + 1
    layout = make_layout(cfg, start=(-1.0, 0.2), yaw=0.3, obstacles={0: (0.8, 0.8)})
    state = jit_reset_to(jax.random.key(8), layout)
    scene = mjx.put_model(env.scene_model)

    @jax.jit
    def step_scene(d, action):
        d = d.replace(ctrl=env.wheel_speeds(jnp.clip(action, -1, 1)))
        return jax.lax.fori_loop(0, cfg.n_substeps, lambda _, d: mjx.step(scene, d), d)

    d = mjx.put_data(env.scene_model, env.scene_data(state))
    actions = jax.random.uniform(jax.random.key(9), (20, 2), minval=-1.0, maxval=1.0)
    for action in actions:
        state, d = jit_step(state, action), step_scene(d, action)
        np.testing.assert_allclose(state.pipeline_state.qpos, d.qpos, atol=1e-4)
        np.testing.assert_allclose(state.pipeline_state.qvel, d.qvel, atol=1e-3)
    assert np.linalg.norm(np.asarray(d.qpos[:2]) - layout.start_xy) > 0.05  # it really moved


def test_collision_distances_equal_mujocos_contacts():
    """chassis_clearance gives the distances MJX's sphere-plane and sphere-capsule contacts
    measure (where those contacts exist, obstacle_contacts on), at random poses among random
    layouts, touching or not; with obstacle_contacts off the solver sees only the 3 wheel and
    caster contacts."""
    cfg = envs.default_config("dense").replace(obstacle_contacts=True)
    on, off = envs.NavEnv(cfg), envs.NavEnv(cfg.replace(obstacle_contacts=False))
    chassis = on.ids.chassis_geom

    def distances(key):
        k_layout, k_pose = jax.random.split(key)
        layout = sample_layout(k_layout, cfg)
        data = on.reset_to(k_layout, layout).pipeline_state
        pose = jax.random.uniform(k_pose, (3,), minval=-1.0, maxval=1.0)
        quat = jnp.array([jnp.cos(pose[2] * jnp.pi), 0, 0, jnp.sin(pose[2] * jnp.pi)])
        qpos = data.qpos.at[:2].set(pose[:2] * cfg.arena_half_size).at[3:7].set(quat)
        data = mjx.collision(on.mjx_model, mjx.kinematics(on.mjx_model, data.replace(qpos=qpos)))
        contact = data._impl.contact
        other = jnp.where(contact.geom1 == chassis, contact.geom2, contact.geom1)
        involved = (contact.geom1 == chassis) | (contact.geom2 == chassis)
        walls_then_capsules = np.concatenate([on.ids.wall_geoms, on.ids.obstacle_geoms])
        match = involved[None] & (other[None] == walls_then_capsules[:, None])
        mujocos = jnp.sum(jnp.where(match, contact.dist[None], 0.0), axis=1)
        ours = on.chassis_clearance(data, layout.obstacle_xy)
        # the default env reads the chassis from the robot-only model: the same distances
        robot = off.reset_to(k_layout, layout).pipeline_state
        robot = mjx.kinematics(off.mjx_model, robot.replace(qpos=qpos))
        return ours, mujocos, match.sum(1), off.chassis_clearance(robot, layout.obstacle_xy)

    keys = jax.random.split(jax.random.key(7), 256)
    ours, mujocos, pairs, robot_only = jax.jit(jax.vmap(distances))(keys)
    assert np.all(np.asarray(pairs) == 1)  # one contact per wall and obstacle, none missed
    np.testing.assert_allclose(ours, mujocos, atol=1e-5)
    np.testing.assert_allclose(robot_only, ours, atol=1e-5)
    assert 0 < np.mean(np.asarray(ours).min(-1) < 0) < 0.9  # both kinds of pose were drawn
    assert mjx.make_data(off.mjx_model)._impl.contact.dist.shape == (3,)
    assert mjx.make_data(on.mjx_model)._impl.contact.dist.shape == (3 + len(pairs[0]),)


def test_goal_success_and_time_limit(env, jit_step, jit_reset_to):
    cfg = env.cfg
    layout = make_layout(cfg, start=(0.0, 0.0), goal=(0.6, 0.0))
    states = drive(env, jit_step, jit_reset_to(jax.random.key(5), layout), [1.0, 0.0], 30)
    ends = [i for i, s in enumerate(states) if bool(s.done)]
    assert ends
    win = states[ends[0]]
    assert float(win.metrics["success"]) == 1.0 and bool(win.terminated)
    assert float(win.metrics["distance_to_goal"]) < cfg.goal_radius
    assert float(win.reward) > cfg.reward.goal_bonus - 1
    # approaching the goal: r_dis positive before the end
    assert float(states[ends[0] - 1].metrics["reward/r_dis"]) > 0

    states = drive(env, jit_step, jit_reset_to(jax.random.key(6), layout), [0.0, 0.0], 40)
    assert not any(bool(s.done) for s in states[:40])
    last = states[40]
    assert bool(last.truncated) and not bool(last.terminated) and bool(last.done)
    assert float(last.metrics["timeout"]) == 1.0


def test_layouts_are_random_and_feasible():
    cfg = envs.default_config("dense")
    layouts = jax.jit(jax.vmap(lambda k: sample_layout(k, cfg)))(
        jax.random.split(jax.random.key(0), 512)
    )
    start, goal, obst = (
        np.asarray(x) for x in (layouts.start_xy, layouts.goal_xy, layouts.obstacle_xy)
    )
    assert len(np.unique(start.round(4), axis=0)) == 512
    assert len(np.unique(goal.round(4), axis=0)) == 512
    assert np.all(np.linalg.norm(goal - start, axis=-1) >= cfg.min_goal_distance)
    placed = np.asarray(layouts.parked) == 0
    assert placed.mean() > 0.95
    robot_r = cfg.robot.collision_radius
    pillars = obst[:, : cfg.num_pillars]
    movers = obst[:, cfg.num_pillars :]
    inside = np.all(np.abs(pillars) < cfg.arena_half_size, axis=-1)
    for point, clearance in ((start, cfg.start_clearance), (goal, cfg.start_clearance)):
        gap = np.linalg.norm(pillars - point[:, None], axis=-1) - cfg.pillar_radius - robot_r
        assert np.all(gap[inside] >= clearance - 1e-5)
    gap = np.linalg.norm(movers - start[:, None], axis=-1) - cfg.mover_radius - robot_r
    inside = np.all(np.abs(movers) < cfg.arena_half_size, axis=-1)
    assert np.all(gap[inside] >= cfg.mover_start_clearance - 1e-5)
    pair = np.linalg.norm(pillars[:, :, None] - pillars[:, None], axis=-1)
    pair += np.eye(cfg.num_pillars) * 1e3
    assert np.all(pair >= 2 * cfg.pillar_radius + passage_width(cfg) - 1e-5)


def test_movers_move_and_bounce():
    from envs.layout import advance_movers

    xy = jnp.array([[1.8, 0.0], [0.0, 0.0]])
    vel = jnp.array([[0.5, 0.1], [0.0, 0.0]])
    nxt, v = advance_movers(xy, vel, jnp.array([0.15, 0.15]), 2.0, 0.2)
    # 1.8 + 0.1 = 1.9 is past the bound 1.85: reflected to 1.8, velocity flipped
    np.testing.assert_allclose(np.asarray(nxt), [[1.8, 0.02], [0.0, 0.0]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(v), [[-0.5, 0.1], [0.0, 0.0]])


@pytest.fixture(scope="module")
def batched_dynamic():
    env = envs.AutoReset(envs.make("dynamic", episode_length=20), reset_chunks=8)
    batch = 64  # chunks of 8 envs

    @jax.jit
    def rollout(state, key):
        def body(state, key):
            action = jax.random.uniform(key, (batch, 2), minval=-1, maxval=1)
            nxt = env.step_batch(state, action)  # as the trainers step
            # the per-env way from the same state: a reset for every env, kept where one ended
            ref = jax.vmap(env.step)(state, action)
            pairs = [
                (jax.random.key_data(a), jax.random.key_data(b))
                if jnp.issubdtype(a.dtype, jax.dtypes.prng_key) else (a, b)
                for a, b in zip(jax.tree.leaves(nxt), jax.tree.leaves(ref), strict=True)
            ]  # fmt: skip
            floats = [jnp.max(jnp.abs(a - b), initial=0.0) for a, b in pairs if a.dtype.kind == "f"]
            exact = [jnp.all(a == b) for a, b in pairs if a.dtype.kind != "f"]
            return nxt, (nxt.reward, nxt.done, nxt.info["goal_xy"], nxt.obs, nxt.info["final_obs"],
                         jnp.max(jnp.stack(floats)), jnp.all(jnp.stack(exact)))  # fmt: skip

        return jax.lax.scan(body, state, jax.random.split(key, 250))

    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))
    # staggered step counters, so that episodes end on most steps, a few at a time; 12 envs
    # time out together on the first step (more than a chunk)
    offset = jax.random.randint(jax.random.key(4), (batch,), 0, 15).at[:12].set(19)
    state = state.replace(info={**state.info, "step": offset})
    return env, state, rollout


def test_long_batched_rollout_finite_and_autoreset_draws_new_layouts(batched_dynamic):
    """64 envs x 500 steps of AutoReset.step_batch, which resets only the finished envs (8 at a
    time here): each step equals vmap(AutoReset.step) from the same state, which resets every
    env and keeps the finished envs' resets, on steps that end no episode, fewer than a chunk and
    several chunks of them; finished envs start new layouts; terminal observations are kept."""
    env, state, rollout = batched_dynamic
    goal0 = np.asarray(state.info["goal_xy"])
    total_done, finished = 0, []
    for i in range(2):
        out = rollout(state, jax.random.key(i + 1))
        state, (reward, done, goal, obs, final_obs, float_gap, exact) = out
        assert float(float_gap.max()) < 1e-4 and bool(exact.all())
        assert np.isfinite(np.asarray(reward)).all() and np.isfinite(np.asarray(obs)).all()
        total_done += int(done.sum())
        done = np.asarray(done)
        finished += done.sum(axis=1).tolist()
        goal = np.asarray(goal)
        # the state returned on the step that ends an episode holds the next episode's layout:
        # a new goal, different from the one of the step before
        t, b = np.nonzero(done[1:])
        assert len(t) > 0
        assert np.all(np.linalg.norm(goal[t + 1, b] - goal[t, b], axis=-1) > 1e-4)
        if i == 0:
            assert np.all(np.linalg.norm(goal[-1] - goal0, axis=-1) > 1e-4)
        # the terminal observation is kept apart from the reset observation
        obs, final_obs = np.asarray(obs), np.asarray(final_obs)
        assert np.all(np.abs(obs[done] - final_obs[done]).max(-1) > 0)
        np.testing.assert_array_equal(obs[~done], final_obs[~done])
    assert total_done >= 64 * 500 // 20
    assert finished[0] > 8 and 0 in finished and any(0 < n <= 8 for n in finished), finished
    z = np.asarray(state.pipeline_state.qpos[:, 2])
    assert np.all(np.abs(z - 0.033) < 0.02)  # upright on its wheels


def test_four_line_searches_solve_as_eight_do(batched_dynamic):
    """The default 4 line-search iterations per solver iteration give the physics of 8 (batched,
    every one runs): 20 substeps of 64 envs mid-drive agree to float rounding (2 would not)."""
    env, state, rollout = batched_dynamic
    state = rollout(state, jax.random.key(7))[0]  # 250 random-command steps in

    def substeps(model):
        step = lambda d, _: (mjx.step(model, d), d.qpos)
        return jax.jit(jax.vmap(lambda d: jax.lax.scan(step, d, length=20)[1]))

    qpos = substeps(env.mjx_model)(state.pipeline_state)
    assert env.mjx_model.opt.ls_iterations == 4
    eight = envs.make("dynamic", episode_length=20, solver_ls_iterations=8).mjx_model
    np.testing.assert_allclose(qpos, substeps(eight)(state.pipeline_state), atol=1e-5)


def test_autoreset_rejects_a_bad_chunk_count(env):
    with pytest.raises(ValueError, match="reset_chunks must be positive, got 0"):
        envs.AutoReset(env, reset_chunks=0)


def test_autoreset_state_steps_like_a_fully_consistent_one(env, jit_step):
    """AutoReset carries only the integration state of the new episode (wrappers.STATE_FIELDS);
    stepping it must equal stepping the same state with every derived array recomputed."""
    wrapped = envs.AutoReset(env)
    action = jnp.array([0.6, 0.3])

    @jax.jit
    def until_first_reset(key):
        # the time limit ends the episode at the latest
        state = wrapped.step(wrapped.reset(key), action)
        return jax.lax.while_loop(lambda s: ~s.done, lambda s: wrapped.step(s, action), state)

    state = until_first_reset(jax.random.PRNGKey(5))
    assert bool(state.done)
    forward = jax.jit(mjx.forward)
    consistent = state.replace(pipeline_state=forward(env.mjx_model, state.pipeline_state))
    a, b = jit_step(state, action), jit_step(consistent, action)
    for x, y in ((a.pipeline_state.qpos, b.pipeline_state.qpos),
                 (a.pipeline_state.qvel, b.pipeline_state.qvel), (a.obs, b.obs),
                 (a.reward, b.reward)):  # fmt: skip
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", envs.scene_names())
def test_contract_every_scene(name):
    env = envs.AutoReset(envs.make(name, num_lidar_beams=16))
    batch = 3

    @jax.jit  # one compile per scene: the auto-reset step holds a reset already
    def reset_and_step(keys):
        state = jax.vmap(env.reset)(keys)
        return state, jax.vmap(env.step)(state, jnp.zeros((batch, env.action_size)))

    state, nxt = reset_and_step(jax.random.split(jax.random.key(0), batch))
    assert state.obs.shape == (batch, env.observation_size) == (batch, 16 + 7)
    assert state.obs.dtype == jnp.float32
    for field in ("reward", "done", "terminated", "truncated"):
        assert getattr(nxt, field).shape == (batch,)
    assert nxt.terminated.dtype == jnp.bool_ and nxt.truncated.dtype == jnp.bool_
    assert set(state.metrics) == set(nxt.metrics)
    for key, value in nxt.metrics.items():
        assert value.shape == (batch,), key
        assert np.isfinite(np.asarray(value)).all(), key
    assert env.discrete_actions.shape == (15, 2)
    assert jax.tree.structure(state) == jax.tree.structure(nxt)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"num_lidar_beams": 0}, "num_lidar_beams"),
        ({"num_lidar_beams": 361}, "num_lidar_beams"),
        ({"num_pillars": -1}, "num_pillars"),
        ({"arena_half_size": -2.0}, "arena_half_size"),
        ({"episode_length": 0}, "episode_length"),
        ({"num_pillars": 60}, "num_pillars=60"),
        ({"sim_dt": 0.03}, "control_dt"),
        ({"mover_speed": (0.2, 0.1)}, "mover_speed"),
        ({"solver_iterations": 0}, "solver_iterations must be positive, got 0"),
        ({"solver_ls_iterations": -1}, "solver_ls_iterations"),
        ({"lidar_frames": 0}, "lidar_frames must be in"),
        ({"lidar_frames": 9}, "lidar_frames must be in"),
    ],
)
def test_bad_config_raises_naming_the_value(overrides, message):
    with pytest.raises(ValueError, match=message):
        envs.default_config("dynamic").replace(**overrides).validate()


def test_lidar_frames_append_the_previous_scans_and_restart_with_each_episode():
    """With lidar_frames=3 the observation is the single-scan one followed by the scans of the
    two steps before (the first scan standing in for those before an episode's start), the same
    physics underneath; an auto-reset starts the history anew."""
    beams, frames, length = 8, 3, 4
    single_env = envs.AutoReset(envs.make("dynamic", num_lidar_beams=beams, episode_length=length))
    stacked_env = envs.AutoReset(
        envs.make("dynamic", num_lidar_beams=beams, episode_length=length, lidar_frames=frames)
    )
    assert stacked_env.observation_size == beams * frames + 7
    actions = jax.random.uniform(jax.random.PRNGKey(1), (2 * length + 1, 2), minval=-1.0)

    def rollout(env):
        def step(state, action):
            state = env.step(state, action)
            return state, (state.obs, state.done)

        first = env.reset(jax.random.PRNGKey(0))
        _, (obs, done) = jax.lax.scan(step, first, actions)
        return jnp.concatenate([first.obs[None], obs]), jnp.concatenate([jnp.zeros(1, bool), done])

    single, _ = jax.jit(lambda: rollout(single_env))()
    stacked, done = jax.jit(lambda: rollout(stacked_env))()
    single, stacked, done = np.asarray(single), np.asarray(stacked), np.asarray(done)
    assert done.sum() == 2  # two episodes end: the history restarts twice
    np.testing.assert_allclose(stacked[:, : beams + 7], single, atol=1e-6)
    scans = single[:, :beams]
    for t in range(len(scans)):
        start = max(i for i in range(t + 1) if i == 0 or done[i])  # the episode's first step
        expected = [scans[max(t - k, start)] for k in (1, 2)]
        np.testing.assert_allclose(stacked[t, beams + 7 :], np.concatenate(expected), atol=1e-6)


def test_solver_iterations_reach_the_model():
    """The scene's solver settings are the compiled model's and MJX's (default 4 / 4)."""
    default = build_model(envs.default_config("dynamic"))[0].opt
    assert (default.iterations, default.ls_iterations) == (4, 4)
    cfg = envs.default_config("dynamic").replace(solver_iterations=2, solver_ls_iterations=3)
    model = build_model(cfg)[0]
    assert (model.opt.iterations, model.opt.ls_iterations) == (2, 3)
    mx = mjx.put_model(model)
    assert (mx.opt.iterations, mx.opt.ls_iterations) == (2, 3)


def test_unknown_scene():
    with pytest.raises(ValueError, match="unknown scene 'moon'"):
        envs.make("moon")

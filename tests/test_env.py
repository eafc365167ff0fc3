"""MiningEnv: specs, collector auto-reset, observation/reward on constructed layouts, resets."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from deepsea_rl.config import EnvConfig
from deepsea_rl.env import MiningEnv, make_env
from deepsea_rl.scenarios import Layout

QUIET = {"noise": {"enabled": False}, "soil": {"random_resistance": False}}


def layout(waypoints, obstacles=(), start=(0.0, 0.0, 0.0), max_steps=600, n=1) -> Layout:
    """A fixed layout repeated ``n`` times."""
    wp = torch.tensor(waypoints, dtype=torch.float32).view(1, -1, 2)
    obs = torch.tensor(obstacles, dtype=torch.float32).view(1, -1, 3)
    return Layout(
        start=torch.tensor([start]).expand(n, 3).clone(),
        waypoints=wp.expand(n, -1, -1).clone(),
        num_waypoints=torch.full((n,), wp.shape[1]),
        obstacles=obs.expand(n, -1, -1).clone(),
        obstacle_mask=torch.ones(n, obs.shape[1], dtype=torch.bool),
        max_steps=torch.full((n,), max_steps),
        kind=torch.zeros(n, dtype=torch.int64),
        batch_size=[n],
    )


def fixed_env(lay: Layout, **cfg) -> MiningEnv:
    merged = {**QUIET, **cfg, "num_envs": lay.batch_size[0]}
    return MiningEnv(EnvConfig.from_dict(merged), seed=0, fixed_layout=lay)


def drive(env: MiningEnv, action: float = 1.0, steps: int = 1000):
    """Step with a constant action until the first done; return the list of step outputs."""
    td = env.reset()
    outs = []
    for _ in range(steps):
        td["action"] = torch.full((env.batch_size[0], 4), action)
        td = env.step(td)
        outs.append(td["next"].clone())
        if td["next", "done"].any():
            break
        td = td["next"]
    return outs


@pytest.mark.parametrize("scenario", ["free", "roe", "ope", "dte"])
def test_check_env_specs(scenario):
    """TorchRL's check_env_specs passes for every scenario."""
    check_env_specs(make_env(scenario, num_envs=4, seed=1))


def test_unbatched_specs_for_modules():
    """Unbatched specs expose the per-episode shapes (12 observations, 4 actions)."""
    env = make_env("dte", num_envs=8)
    assert env.observation_spec_unbatched["observation"].shape == (12,)
    assert env.action_spec_unbatched.shape == (4,)
    assert env.batch_size == (8,)


def test_collector_auto_resets_finished_episodes():
    """Under Collector, an episode ending at step t starts afresh at t + 1 (step_count 0)."""
    env = make_env("dte", num_envs=4, seed=3, max_steps=20)
    collector = Collector(env, policy=None, frames_per_batch=4 * 50, total_frames=4 * 50)
    batch = next(iter(collector))
    collector.shutdown()
    done = batch["next", "done"].squeeze(-1)
    assert done.sum() >= 8  # 4 envs x 2 timeouts at least
    after = batch["step_count"].squeeze(-1)[:, 1:][done[:, :-1]]
    assert (after == 0).all()
    assert batch["next", "step_count"].max().item() == 20


def test_observation_matches_hand_computation_noise_off():
    """Reset observation of a constructed layout equals Eq. 9 computed by hand."""
    env = fixed_env(layout([[60.0, 0.0]], [[20.0, 10.0, 5.0]]))
    obs = env.reset()["observation"][0]
    d_ro = math.hypot(20, 10) - 5
    expected = [
        0.2,
        d_ro / 15 - 1,
        0.0,
        -math.atan2(10, 20) / math.pi,
        -1,
        -1,
        0.4 / 4.8,
        0,
        0,
        0,
        0,
        0,
    ]
    assert obs.tolist() == pytest.approx(expected, abs=1e-6)


def test_observation_during_motion_uses_side_speeds_and_accelerations():
    """After one step: V_L, V_R, A_x, A_ω and slips in the observation match the true state."""
    env = fixed_env(layout([[90.0, 0.0]]))
    td = env.reset()
    td["action"] = torch.tensor([[0.0, 0.0, 1.0, 1.0]])
    nxt = env.step(td)["next"]
    v, w = nxt["speed"].item(), nxt["yaw_rate"].item()
    half = env.config.robot.track_gauge / 2
    obs = nxt["observation"][0]
    assert obs[4].item() == pytest.approx((v - w * half) / 0.5 - 1, abs=1e-6)
    assert obs[5].item() == pytest.approx((v + w * half) / 0.5 - 1, abs=1e-6)
    assert obs[6].item() == pytest.approx((v / 0.5 + 0.4) / 4.8, abs=1e-6)
    assert obs[7].item() == pytest.approx(w / 0.5 / 2.2, abs=1e-6)
    assert obs[8:].tolist() == pytest.approx(nxt["slip"][0].tolist(), abs=1e-7)
    # no obstacles: D_RO = 30 m and φ_RO = π/2
    assert obs[1].item() == 1.0 and obs[3].item() == pytest.approx(0.5)


def test_noise_on_perturbs_observation_within_bound():
    """With noise, D_RT is perturbed but by at most 2·(μ√2) = √2 m; noise off is exact."""
    lay = layout([[60.0, 0.0]], [[20.0, 10.0, 5.0]], n=256)
    noisy = MiningEnv(EnvConfig(num_envs=256), seed=1, fixed_layout=lay).reset()["observation"]
    exact = fixed_env(lay).reset()["observation"]
    d_noisy = (noisy[:, 0] + 1) * 50
    assert (d_noisy - 60).abs().max().item() <= math.sqrt(2) + 1e-4
    assert (noisy[:, 0] != exact[:, 0]).float().mean() > 0.9
    assert torch.equal(noisy[:, 4:], exact[:, 4:])  # speeds and slips carry no noise


def _observe_with_noise(obstacles, obstacle_shift, true_pick: bool) -> torch.Tensor:
    """Eq. 9 observation of a robot at the origin (heading 0) whose obstacles' noise is given."""
    from dataclasses import replace

    from deepsea_rl.dynamics import initial_state
    from deepsea_rl.env import observe

    env = fixed_env(layout([[60.0, 0.0]], obstacles))
    consts = replace(env._constants, nearest_by_true_distance=true_pick)
    obs = torch.tensor([obstacles], dtype=torch.float32)
    noise = torch.cat((torch.zeros(1, 4), torch.tensor([obstacle_shift]).view(1, -1)), dim=-1)
    zero = torch.zeros(1)
    return observe(
        initial_state(1),
        zero,
        zero,
        torch.tensor([[60.0, 0.0]]),
        obs,
        torch.ones(1, len(obstacles), dtype=torch.bool),
        noise,
        consts,
    )[0]


@pytest.mark.parametrize("true_pick", [False, True])
def test_nearest_obstacle_pick_noisy_or_true(true_pick):
    """A (true 15 m, noisy 17 m) vs B (16 m): SPEC picks B by noisy distance, the switch A."""
    obs = _observe_with_noise([[20.0, 0.0, 5.0], [0.0, 21.0, 5.0]], [2.0, 0.0, 0.0, 0.0], true_pick)
    d_ro, phi = (17.0, 0.0) if true_pick else (16.0, -math.pi / 2)
    assert obs[1].item() == pytest.approx(d_ro / 15 - 1, abs=1e-6)
    assert obs[3].item() == pytest.approx(phi / math.pi, abs=1e-6)


@pytest.mark.parametrize("true_pick", [False, True])
def test_detection_by_noisy_or_true_distance(true_pick):
    """True surface 29.5 m, noisy 30.5 m: undetected from noise; by true distance, seen at 30 m."""
    obs = _observe_with_noise([[34.5, 0.0, 5.0]], [1.0, 0.0], true_pick)
    assert obs[1].item() == pytest.approx(1.0)  # D_RO = 30 m either way (clamped)
    assert obs[3].item() == pytest.approx(0.0 if true_pick else 0.5)


def test_goal_terminates_with_plus_60():
    """Driving straight at a target 8 m ahead: goal, terminated, not truncated, reward +60."""
    outs = drive(fixed_env(layout([[8.0, 0.0]])))
    last = outs[-1]
    assert last["reward"].item() == 60.0
    assert last["terminated"].item() and last["terminal"].item() and not last["truncated"].item()
    assert last["events", "goal"].item() and last["target_distance"].item() <= 3.0


def test_collision_terminates_with_minus_120():
    """An obstacle straight ahead: collision, terminated, reward -120, surface distance <= R_eff."""
    outs = drive(fixed_env(layout([[100.0, 0.0]], [[12.0, 0.0, 2.0]])))
    last = outs[-1]
    assert last["reward"].item() == -120.0 and last["events", "collision"].item()
    assert last["terminated"].item() and not last["truncated"].item()
    assert last["obstacle_distance"].item() <= 3.355
    # earlier, inside the safety radius, the step reward carried r_OA = -1
    assert any(o["reward_terms", "r_oa"].item() == -1.0 for o in outs[:-1])


@pytest.mark.parametrize("terminal_timeout", [True, False])
def test_timeout_is_truncation_never_termination(terminal_timeout):
    """Timeout: truncated and -5, never terminated; `terminal` follows the switch."""
    env = fixed_env(layout([[100.0, 0.0]], max_steps=3), timeout_is_terminal=terminal_timeout)
    outs = drive(env)
    assert len(outs) == 3
    last = outs[-1]
    assert last["reward"].item() == -5.0 and last["events", "timeout"].item()
    assert last["truncated"].item() and last["done"].item() and not last["terminated"].item()
    assert last["terminal"].item() is terminal_timeout


def test_waypoints_switch_target_without_ending():
    """Reaching a non-final waypoint switches the target and the episode goes on."""
    outs = drive(fixed_env(layout([[4.0, 0.0], [40.0, 0.0]])), steps=12)
    idx = [o["waypoint_index"].item() for o in outs]
    assert idx[0] == 0 and idx[-1] == 1 and not outs[-1]["done"].item()
    switched = idx.index(1)
    assert outs[switched]["target"][0].tolist() == [40.0, 0.0]


def test_passed_waypoint_by_hand():
    """Past = beyond the line through w_k normal to the bisector of its in/out segments."""
    from deepsea_rl.env import passed_waypoint

    straight = torch.tensor([[[10.0, 0.0], [20.0, 0.0], [30.0, 0.0]]])
    corner = torch.tensor([[[10.0, 0.0], [20.0, 0.0], [20.0, 10.0]]])
    u_turn = torch.tensor([[[10.0, 0.0], [20.0, 0.0], [10.0, 0.0]]])

    def past(wp, k, x, y):
        t = torch.tensor
        return passed_waypoint(t([x]), t([y]), wp, t([k])).item()

    assert not past(straight, 0, 9.0, 5.0) and past(straight, 0, 11.0, 5.0)  # k=0: out only
    assert not past(corner, 1, 19.0, 0.5)  # normal (1, 1): (-1)(1) + (0.5)(1) = -0.5
    assert past(corner, 1, 19.5, 1.0)  # (-0.5) + 1.0 = 0.5
    assert not past(u_turn, 1, 25.0, 0.0)  # opposite directions: zero normal, never past


@pytest.mark.parametrize("switch", [True, False])
def test_missed_waypoint_switches_once_passed(switch):
    """Driving 5 m beside a waypoint: LOS switching moves on; SPEC-literal switching does not."""
    lay = layout([[10.0, 5.0], [60.0, 5.0]])
    outs = drive(fixed_env(lay, waypoint_pass_switch=switch), steps=40)
    idx = [o["waypoint_index"].item() for o in outs]
    assert min(o["target_distance"].item() for o in outs if o["waypoint_index"].item() == 0) > 3
    xs = [o["pose"][0, 0].item() for o in outs]
    if switch:
        first = idx.index(1)  # info reports the step's target: the switch shows one step later
        assert xs[first - 2] <= 10.0 < xs[first - 1]  # switched in the step that crossed x = 10
    else:
        assert set(idx) == {0}


def test_path_length_after_by_hand():
    """The path beyond waypoint k: the segments from w_k to the last used waypoint (m)."""
    from deepsea_rl.env import path_length_after

    wp = torch.tensor([[[10.0, 0.0], [20.0, 0.0], [20.0, 10.0]]]).expand(2, -1, -1)
    used = torch.tensor([3, 2])  # the second row uses two waypoints (the third is padding)
    after = [path_length_after(wp, used, torch.tensor([k, k])).tolist() for k in (0, 1, 2)]
    assert after == [[20.0, 10.0], [10.0, 0.0], [0.0, 0.0]]


def test_path_goal_distance_observes_the_distance_along_the_path():
    """env.path_goal_distance: D_RT = 4 m to w_0 + 36 m beyond it; one target: unchanged."""
    on = fixed_env(layout([[4.0, 0.0], [40.0, 0.0]]), path_goal_distance=True).reset()
    off = fixed_env(layout([[4.0, 0.0], [40.0, 0.0]])).reset()
    assert on["observation"][0, 0].item() == pytest.approx(40.0 / 50.0 - 1.0)
    assert off["observation"][0, 0].item() == pytest.approx(4.0 / 50.0 - 1.0)
    single = layout([[30.0, 5.0]])
    a = drive(fixed_env(single, path_goal_distance=True), steps=5)
    b = drive(fixed_env(single), steps=5)
    assert all(torch.equal(x["observation"], y["observation"]) for x, y in zip(a, b, strict=True))


def test_partial_reset_only_touches_masked_envs():
    """A partial reset re-draws masked episodes and leaves the others exactly as they were."""
    env = make_env("dte", num_envs=4, seed=5)
    td = env.reset()
    for _ in range(5):
        td["action"] = torch.ones(4, 4)
        td = env.step(td)["next"]
    before = td.clone()
    mask = torch.tensor([[True], [False], [True], [False]])
    td["_reset"] = mask
    after = env.reset(td)
    keep = ~mask.squeeze(-1)
    for key in ("pose", "speed", "step_count", "observation", "target"):
        assert torch.equal(after[key][keep], before[key][keep]), key
    assert (after["step_count"][~keep] == 0).all()
    assert (after["speed"][~keep] == 0).all()
    assert not torch.equal(after["pose"][~keep], before["pose"][~keep])


def rollout(seed: int, steps: int = 60):
    torch.manual_seed(0)
    env = make_env("dte", num_envs=8, seed=seed, max_steps=25)
    return env.rollout(steps, break_when_any_done=False)


def test_same_seed_same_rollout():
    """Same seed → identical rollouts (layouts, noise, ξ, resistance, auto-resets)."""
    a, b = rollout(7), rollout(7)
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert torch.equal(a["next", "pose"], b["next", "pose"])


def test_different_seed_different_rollout():
    """Different seeds → different layouts and trajectories."""
    assert not torch.equal(rollout(7)["next", "pose"], rollout(8)["next", "pose"])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"scenario": "maze"}, "maze"),
        ({"num_envs": 0}, "num_envs"),
        ({"max_steps": 0}, "max_steps"),
        ({"scenarios": {"obstacle_radius": [-1.0, 3.0]}}, "obstacle_radius"),
        ({"reward": {"eps2": -1.0}}, "eps2"),
        ({"robot": {"effective_radius": -3.0}}, "effective_radius"),
        ({"reward": {"bogus": 1.0}}, "bogus"),
        ({"reward": {"k1": True}}, "k1"),
        ({"timeout_is_terminal": "yes"}, "timeout_is_terminal"),
    ],
)
def test_bad_config_is_a_clear_value_error(kwargs, match):
    """Bad env configuration raises a ValueError naming the bad value."""
    with pytest.raises(ValueError, match=match):
        EnvConfig.from_dict(kwargs)


def test_nan_action_is_a_clear_value_error():
    """A NaN action raises a ValueError naming it, not an error deep inside torch."""
    env = make_env("roe", num_envs=2)
    td = env.reset()
    td["action"] = torch.tensor([[0.0, float("nan"), 0.0, 0.0], [0.0] * 4])
    with pytest.raises(ValueError, match="nan"):
        env.step(td)


def test_fixed_layout_size_mismatch():
    """A fixed layout whose size differs from num_envs is refused by name."""
    with pytest.raises(ValueError, match="num_envs"):
        MiningEnv(EnvConfig(num_envs=3), fixed_layout=layout([[10.0, 0.0]], n=2))


def _play(env: MiningEnv, actions: torch.Tensor, freeze: bool) -> list:
    """Step ``env`` through ``actions`` [T, B, 4]; with ``freeze``, only the live rows."""
    from tensordict import TensorDict

    env.reset()
    n = env.batch_size[0]
    alive = torch.ones(n, dtype=torch.bool)
    steps = []
    for a in actions:
        nxt = env.step(TensorDict({"action": a}, batch_size=[n])).get("next")
        steps.append((alive.clone(), nxt))
        alive = alive & ~nxt.get("done").reshape(n)
        if freeze:
            env.set_active_rows(alive)
    return steps


def test_set_active_rows_leaves_live_rows_bit_identical():
    """Stepping only the live rows gives the live rows exactly the full-batch results."""
    from deepsea_rl.scenarios import sample_layouts

    g = torch.Generator().manual_seed(5)
    n = 70  # 64 packed rows + a tail of 6
    lay = sample_layouts("ope", n, g)
    lay.max_steps[:] = torch.randint(3, 40, (n,), generator=g)
    actions = torch.rand(40, n, 4, generator=g) * 2 - 1
    full = _play(MiningEnv(EnvConfig(num_envs=n), fixed_layout=lay, seed=2), actions, False)
    env = MiningEnv(EnvConfig(num_envs=n), fixed_layout=lay, seed=2)
    packed = _play(env, actions, True)
    assert env._active is not None  # it did pack
    for (alive, a), (_, b) in zip(full, packed, strict=True):
        for key in a.keys(include_nested=True, leaves_only=True):
            assert torch.equal(a.get(key)[alive], b.get(key)[alive]), key
    dead = ~packed[-1][0]
    assert dead.any() and bool(packed[-1][1].get("done")[dead].all())  # frozen rows report done


def test_set_active_rows_rejects_a_wrong_mask():
    """A mask of the wrong size is a clear error."""
    env = MiningEnv(EnvConfig(num_envs=4))
    with pytest.raises(ValueError, match=r"\[4\] bool mask"):
        env.set_active_rows(torch.ones(3, dtype=torch.bool))


def _random_robot(n: int, gen: torch.Generator):
    """``n`` random robot states near the origin (m, rad, m/s), moving, with some slip."""
    from deepsea_rl.dynamics import RobotState

    return RobotState(
        torch.rand(n, generator=gen) * 10,
        torch.rand(n, generator=gen) * 10 - 5,
        torch.rand(n, generator=gen) * 2 - 1,
        torch.rand(n, generator=gen) * 0.8,
        torch.rand(n, generator=gen) * 0.2 - 0.1,
        torch.rand(n, 4, generator=gen),
        torch.rand(n, 4, generator=gen) * 0.3,
    )


def test_observation_of_the_mirrored_world_is_the_mirrored_observation():
    """observe() of the world mirrored about x (noise off) = mirror_observation(observe()),
    with and without a detected obstacle (the premise of algo.actor_mirror)."""
    from deepsea_rl.dynamics import RobotState
    from deepsea_rl.env import observe
    from deepsea_rl.td3_parts import mirror_observation

    gen = torch.Generator().manual_seed(3)
    env = fixed_env(layout([[60.0, 0.0]], [[20.0, 10.0, 5.0]]))
    n = 8
    swap = [2, 3, 0, 1]
    robot = _random_robot(n, gen)
    mirrored = RobotState(
        robot.x, -robot.y, -robot.heading, robot.speed, -robot.yaw_rate,
        robot.wheel_speed[:, swap], robot.slip[:, swap],
    )  # fmt: skip
    acc_x, acc_w = torch.rand(n, generator=gen), torch.rand(n, generator=gen) - 0.5
    target = torch.tensor([[60.0, 7.0]]).expand(n, 2)
    # obstacle 1 is near (detected from every pose), obstacle 2 beyond the 30 m radius
    obstacles = torch.tensor([[[20.0, 4.0, 5.0], [5.0, 90.0, 3.0]]]).expand(n, 2, 3)
    flip = torch.tensor([1.0, -1.0])
    for mask in (torch.ones(n, 2, dtype=torch.bool), torch.tensor([[False, True]]).expand(n, 2)):
        obs = observe(robot, acc_x, acc_w, target, obstacles, mask, None, env._constants)
        obs_m = observe(
            mirrored, acc_x, -acc_w, target * flip,
            torch.cat((obstacles[..., :2] * flip, obstacles[..., 2:]), -1), mask, None,
            env._constants,
        )  # fmt: skip
        torch.testing.assert_close(obs_m, mirror_observation(obs), rtol=0, atol=1e-6)
        assert (obs[:, 1] < 1).all() if mask[0, 0] else (obs[:, 1] == 1).all()


def test_observation_with_front_and_rear_tracks_swapped_is_the_swapped_observation():
    """observe() with wheel speeds and slips swapped L1<->L2, R1<->R2 (noise off) =
    swap_tracks_observation(observe()) (the premise of algo.track_swap_augment)."""
    from deepsea_rl.dynamics import RobotState
    from deepsea_rl.env import observe
    from deepsea_rl.td3_parts import swap_tracks_observation

    gen = torch.Generator().manual_seed(4)
    env = fixed_env(layout([[60.0, 0.0]], [[20.0, 10.0, 5.0]]))
    n, swap = 8, [1, 0, 3, 2]
    robot = _random_robot(n, gen)
    swapped = RobotState(
        robot.x, robot.y, robot.heading, robot.speed, robot.yaw_rate,
        robot.wheel_speed[:, swap], robot.slip[:, swap],
    )  # fmt: skip
    acc_x, acc_w = torch.rand(n, generator=gen), torch.rand(n, generator=gen) - 0.5
    target = torch.tensor([[60.0, 7.0]]).expand(n, 2)
    obstacles = torch.tensor([[[20.0, 4.0, 5.0]]]).expand(n, 1, 3)
    mask = torch.ones(n, 1, dtype=torch.bool)
    obs = observe(robot, acc_x, acc_w, target, obstacles, mask, None, env._constants)
    obs_s = observe(swapped, acc_x, acc_w, target, obstacles, mask, None, env._constants)
    assert torch.equal(obs_s, swap_tracks_observation(obs))
    assert not torch.equal(obs_s, obs)


def test_tracks_first_transition_equals_the_default_one():
    """transition(tracks_first=True) on to_tracks_first(args) = transition(args), bit for bit
    (what the compiled step runs; eager here)."""
    from deepsea_rl.dynamics import draw_step_noise
    from deepsea_rl.env import _transition_tracks_first, to_tracks_first, transition

    env = make_env("dte", num_envs=37, seed=4)
    env.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        action = torch.rand(37, 4, generator=g) * 2 - 1
        xi, res = draw_step_noise(37, env.params, env._f_rand, env.generator)
        lay = env.layout
        args = (
            env.robot_state, action, xi, res, env._draw_sensor_noise(), lay.waypoints,
            lay.num_waypoints, env._waypoint, env._steps, lay.max_steps, lay.obstacles,
            lay.obstacle_mask,
        )  # fmt: skip
        ref = transition(*args, env._constants)
        got = _transition_tracks_first(*to_tracks_first(args), env._constants)
        assert ref[1].keys() == got[1].keys()
        flat = [*ref[0], *ref[1].values(), *ref[2:]]
        for x, y in zip(flat, [*got[0], *got[1].values(), *got[2:]], strict=True):
            assert x.shape == y.shape and torch.equal(x, y)
        env._robot, env._waypoint, env._steps = ref[0], ref[4], ref[5]


def test_partial_reset_observes_new_episodes_as_a_full_reset_would():
    """The rows-only observation of a partial reset equals the full-batch one of those rows."""
    env = make_env("ope", num_envs=21, seed=6)
    env.reset()
    rows = torch.tensor([0, 5, 6, 20])
    state = env.generator.get_state()
    full = env._observe_at_rest()
    env.generator.set_state(state)
    assert torch.equal(env._observe_at_rest(rows), full[rows])

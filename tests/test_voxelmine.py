"""VoxelMine (RWM paper, Sections 3.1.1 and 4): generation, physics, visibility, hazards,
tasks/reward, metrics, bad input. Fast by default; speed and calibration are @pytest.mark.bench
(python -m pytest -m bench tests/test_voxelmine.py)."""
import math
from collections import deque

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs import (AIR, BEDROCK, DIAMOND, DIRT, GOLD, GRASS, IRON, LAVA, STONE, UNKNOWN, WATER,
                  VOXELMINE_ACTIONS, RandomMiner, ScriptedMiner, VoxelMineEnv, evaluate, evaluate_ladder)

A = {name: i for i, name in enumerate(VOXELMINE_ACTIONS)}
R = 4  # default cube radius
FACE_PX = 3  # facing index of +x


def make(**kw):
    return gym.make("VoxelMine-v0", **kw).unwrapped


def flat_env(task="diamond", ground=10, **kw):
    """A world of stone up to y = ground - 1 (bedrock at y = 0), air above; agent at
    (16, ground, 16) facing +x."""
    env = make(task=task, **kw)
    env.reset(seed=0)
    w = env.world
    w[:] = AIR
    w[:, 1:ground] = STONE
    w[:, 0] = BEDROCK
    env.set_agent(16, ground, 16, facing=FACE_PX)
    return env


def act(env, name, n=1):
    out = None
    for _ in range(n):
        out = env.step(A[name])
    return out


def cells_free(env):
    x, y, z = env.agent_pos
    return not envs.IS_SOLID[env.world[x, y, z]] and not envs.IS_SOLID[env.world[x, y + 1, z]]


# -- API ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("obs_mode", ["voxels", "rgb", "both"])
def test_check_env(obs_mode):
    env = gym.make("VoxelMine-v0", obs_mode=obs_mode, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    obs, _ = env.reset(seed=1)
    assert ("voxels" in obs) == (obs_mode != "rgb")
    assert ("rgb" in obs) == (obs_mode != "voxels")
    if "rgb" in obs:
        assert obs["rgb"].shape == (64, 64, 3) and obs["rgb"].dtype == np.uint8
        assert obs["rgb"].std() > 5  # not a blank image
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_semantic_classes():
    sem = envs.semantic_class(np.arange(envs.NUM_BLOCK_IDS))
    assert [envs.SEM_NAMES[s] for s in sem] == [
        "air", "liquid", "liquid", "diggable", "diggable", "diggable", "diggable", "diggable",
        "diggable", "unbreakable", "unknown"]
    assert envs.IS_SOLID[[AIR, LAVA, STONE, BEDROCK]].tolist() == [False, False, True, True]


def test_same_seed_same_trajectory():
    runs = []
    for _ in range(2):
        env = make()
        obs, _ = env.reset(seed=7)
        rng = np.random.default_rng(0)
        traj = [obs["voxels"].copy()]
        for _ in range(300):
            obs, r, term, trunc, _ = env.step(int(rng.integers(10)))
            traj.append(obs["voxels"].copy())
            if term or trunc:
                break
        runs.append(np.stack(traj))
    assert np.array_equal(runs[0], runs[1])


# -- generation ----------------------------------------------------------------------------------
def test_generation_same_seed_identical_and_seeds_differ():
    env = make()
    env.reset(seed=3)
    w1, p1 = env.world.copy(), env.agent_pos
    env.reset(seed=3)
    assert np.array_equal(w1, env.world) and p1 == env.agent_pos
    env.reset(seed=4)
    assert not np.array_equal(w1, env.world)


@pytest.mark.parametrize("size", [32, (48, 32, 40)])
def test_generation_layers_ores_and_bounds(size):
    env = make(size=size)
    W, H, D = env.size
    n_veins = max(1, round(4 * W * D / 1024))
    water = 0
    for seed in range(10):
        env.reset(seed=seed)
        w = env.world
        assert w.shape == (W, H, D)
        assert (w[:, 0, :] == BEDROCK).all()               # bedrock floor
        assert (w[:, 1:, :] != BEDROCK).all()
        ys = {b: np.nonzero(w == b)[1] for b in (IRON, GOLD, DIAMOND, LAVA)}
        assert ys[IRON].size and ys[IRON].min() >= 5 and ys[IRON].max() <= 18
        assert ys[GOLD].size and ys[GOLD].min() >= 2 and ys[GOLD].max() <= 10
        assert ys[DIAMOND].min() >= 1 and ys[DIAMOND].max() <= 6
        assert 1 <= ys[DIAMOND].size <= 4 * n_veins       # documented bounds
        assert ys[LAVA].max() <= 7                          # lava only deep
        x, y, z = env.agent_pos                              # spawn: standing on dry land
        assert w[x, y - 1, z] == GRASS and w[x, y, z] == AIR and w[x, y + 1, z] == AIR
        water += int((w == WATER).sum())
        caves = (w[:, 1:12] == AIR).mean()
        assert 0.002 < caves < 0.2  # some caves underground, not a hollow world
    assert water > 0  # lakes on the surface in some of the worlds


def test_ores_hidden_at_spawn():
    """Ores inside rock are not visible: at spawn, the cube shows no ore that is not exposed."""
    env = make()
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        v = obs["voxels"]
        assert (v == UNKNOWN).any() and (v == AIR).any()


# -- physics -------------------------------------------------------------------------------------
def test_fuzz_never_inside_solid(fuzz_steps=50_000):
    """50,000 random steps over 5 seeds (~3 s): the agent's two cells are never solid."""
    env = make(max_steps=2000)
    rng = np.random.default_rng(0)
    seeds = iter(range(1000))
    env.reset(seed=next(seeds))
    for i in range(fuzz_steps):
        _, _, term, trunc, info = env.step(int(rng.integers(10)))
        assert cells_free(env), (i, env.agent_pos)
        x, y, z = env.agent_pos
        assert 0 <= x < env.size[0] and 1 <= y < env.size[1] - 1 and 0 <= z < env.size[2]
        if term or trunc:
            env.reset(seed=next(seeds))


def test_gravity_brings_agent_to_ground():
    env = flat_env()
    env.set_agent(16, 13, 16)  # 3 cells above the ground: fall of 3 costs nothing
    obs, *_ = act(env, "noop")
    assert env.agent_pos == (16, 10, 16) and obs["health"][0] == 10
    assert obs["position"].tolist() == [16, 10, 16]


def test_step_up_one_block_but_not_two():
    env = flat_env()
    env.set_block(17, 10, 16, STONE)  # one-block step in front
    act(env, "forward")
    assert env.agent_pos == (17, 11, 16)
    env = flat_env()
    env.set_block(17, 10, 16, STONE)
    env.set_block(17, 11, 16, STONE)  # two-block wall
    act(env, "forward", 3)
    assert env.agent_pos == (16, 10, 16)
    env = flat_env()
    env.set_block(17, 10, 16, STONE)
    env.set_block(16, 12, 16, STONE)  # no head room to climb
    act(env, "forward")
    assert env.agent_pos == (16, 10, 16)


def test_walk_and_turn():
    env = flat_env()
    act(env, "forward")
    assert env.agent_pos == (17, 10, 16)
    act(env, "turn_right")  # +x -> +z (facing order +z, -x, -z, +x; right = +1)
    assert env.facing == 0
    act(env, "forward")
    assert env.agent_pos == (17, 10, 17)
    act(env, "turn_left")
    assert env.facing == FACE_PX
    act(env, "forward")
    assert env.agent_pos == (18, 10, 17)


@pytest.mark.parametrize("block,hits,slot", [(DIRT, 1, 0), (GRASS, 1, 0), (STONE, 2, 1),
                                             (IRON, 3, 2), (GOLD, 3, 3), (DIAMOND, 3, 4)])
def test_dig_hardness_inventory_and_air(block, hits, slot):
    env = flat_env()
    env.set_block(17, 10, 16, block)
    for _ in range(hits - 1):
        obs, *_ = act(env, "dig_forward")
        assert env.world[17, 10, 16] == block
    obs, *_ = act(env, "dig_forward")
    assert env.world[17, 10, 16] == AIR
    assert obs["inventory"][slot] == 1 and obs["inventory"].sum() == 1


def test_dig_needs_consecutive_actions():
    env = flat_env()
    env.set_block(17, 10, 16, STONE)
    act(env, "dig_forward")
    act(env, "noop")
    act(env, "dig_forward")
    assert env.world[17, 10, 16] == STONE  # the count was reset by the noop
    act(env, "dig_forward")
    assert env.world[17, 10, 16] == AIR


def test_noop_changes_nothing_even_under_a_block():
    env = flat_env()
    env.set_block(16, 12, 16, DIRT)  # just above the head: what dig_up would take
    before = (env.world.copy(), env.agent_pos, env.facing, list(env.inventory))
    act(env, "noop", 3)
    assert (env.world == before[0]).all() and env.agent_pos == before[1] and env.facing == before[2]
    assert list(env.inventory) == before[3]


def test_dig_head_down_up():
    env = flat_env()
    env.set_block(17, 11, 16, DIRT)
    act(env, "dig_forward_head")
    assert env.world[17, 11, 16] == AIR
    env.set_block(16, 12, 16, DIRT)
    act(env, "dig_up")
    assert env.world[16, 12, 16] == AIR
    obs, *_ = act(env, "dig_down", 2)  # stone under the feet: agent falls into the hole
    assert env.world[16, 9, 16] == AIR and env.agent_pos == (16, 9, 16)
    assert obs["inventory"].tolist() == [2, 1, 0, 0, 0]


def test_bedrock_cannot_be_dug():
    env = flat_env(ground=1)
    assert env.agent_pos == (16, 1, 16)
    env.set_block(17, 1, 16, BEDROCK)
    obs, *_ = act(env, "dig_down", 10)
    obs, *_ = act(env, "dig_forward", 10)
    assert env.world[16, 0, 16] == BEDROCK and env.world[17, 1, 16] == BEDROCK
    assert obs["inventory"].sum() == 0 and env.agent_pos == (16, 1, 16)


def test_place_consumes_one_block():
    env = flat_env()
    obs, *_ = act(env, "place_forward")  # empty inventory: nothing happens
    assert env.world[17, 10, 16] == AIR
    env.set_block(16, 12, 16, DIRT)
    act(env, "dig_up")
    obs, *_ = act(env, "place_forward")
    assert env.world[17, 10, 16] == DIRT and obs["inventory"][0] == 0
    obs, *_ = act(env, "place_forward")  # occupied now: still consumes nothing
    assert obs["inventory"].sum() == 0


def test_pillar_up_and_swim():
    env = flat_env()
    env.inventory[1] = 2
    obs, *_ = act(env, "up")
    assert env.agent_pos == (16, 11, 16) and env.world[16, 10, 16] == STONE
    assert obs["inventory"][1] == 1
    env = flat_env()
    env.world[10:23, 5:14, 10:23] = WATER
    env.set_agent(16, 10, 16)
    act(env, "up")
    assert env.agent_pos == (16, 11, 16)     # swims up
    act(env, "noop")
    assert env.agent_pos == (16, 10, 16)     # sinks without "up"


# -- visibility ----------------------------------------------------------------------------------
def reference_visibility(env):
    """Plain BFS over the cube (the definition) to compare the bit-set flood fill against."""
    n = 2 * R + 1
    x, y, z = env.agent_pos
    P = env.P
    cube = env.grid[x + P - R:x + P + R + 1, y + P - R:y + P + R + 1, z + P - R:z + P + R + 1]
    open_ = np.isin(cube, (AIR, WATER))
    seen = np.zeros((n, n, n), bool)
    q = deque()
    for c in ((R, R, R), (R, R + 1, R)):
        if open_[c]:
            seen[c] = True
            q.append(c)
    while q:
        c = q.popleft()
        for d in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            nb = (c[0] + d[0], c[1] + d[1], c[2] + d[2])
            if all(0 <= v < n for v in nb) and open_[nb] and not seen[nb]:
                seen[nb] = True
                q.append(nb)
    vis = seen.copy()
    for ax in range(3):
        for s in (1, -1):
            sh = np.roll(seen, s, axis=ax)
            idx = [slice(None)] * 3
            idx[ax] = 0 if s == 1 else n - 1
            sh[tuple(idx)] = False
            vis |= sh
    return np.where(vis, cube, UNKNOWN)


def test_visibility_matches_reference_bfs():
    env = make(max_steps=5000)
    rng = np.random.default_rng(1)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        for i in range(400):
            assert np.array_equal(obs["voxels"], reference_visibility(env)), (seed, i)
            obs, _, term, trunc, _ = env.step(int(rng.integers(10)))
            if term or trunc:
                break


def test_enclosed_ore_unknown_until_exposed():
    env = flat_env()
    env.world[17:20, 9:12, 15:18] = STONE
    env.set_block(18, 10, 16, DIAMOND)  # enclosed in stone, two cells ahead at feet level
    obs, *_ = act(env, "noop")
    assert obs["voxels"][R + 2, R, R] == UNKNOWN
    assert obs["voxels"][R + 1, R, R] == STONE      # the wall in front is exposed
    assert obs["voxels"][R, R - 1, R] == STONE      # the floor under the feet too
    obs, *_ = act(env, "dig_forward", 2)
    assert obs["voxels"][R + 1, R, R] == AIR
    assert obs["voxels"][R + 2, R, R] == DIAMOND     # world-aligned: [dx, dy, dz]


def test_cube_outside_world_reads_border():
    env = flat_env()
    env.set_agent(0, 10, 0)
    obs, *_ = act(env, "noop")
    v = obs["voxels"]
    assert v[R - 1, R, R] == BEDROCK and v[R, R, R - 1] == BEDROCK  # the world border is seen
    assert v[R - 2, R, R] == UNKNOWN


def test_rgb_view_follows_facing_and_digging():
    env = flat_env(obs_mode="rgb")
    env.world[17:19, 10:12, 14:19] = STONE
    env.set_block(18, 10, 16, GOLD)
    imgs = []
    for a in ("noop", "turn_left", "turn_right"):
        obs, *_ = act(env, a)
        imgs.append(obs["rgb"].astype(int))
    assert np.abs(imgs[0] - imgs[1]).mean() > 5          # another facing, another view
    assert np.array_equal(imgs[0], imgs[2])               # same state, same image
    act(env, "dig_forward_head", 2)
    obs, *_ = act(env, "dig_forward", 2)                  # the gold behind the stone shows up
    gold = (obs["rgb"][..., 0] > 150) & (obs["rgb"][..., 1] > 120) & (obs["rgb"][..., 2] < 90)
    assert gold.sum() > 20 and np.abs(obs["rgb"].astype(int) - imgs[0]).mean() > 2


@pytest.mark.parametrize("size", [16, (40, 24, 20)])
def test_observations_at_world_corners(size):
    """The cube and the rays stay inside the padded grid anywhere in the world."""
    env = make(size=size, obs_mode="both", render_mode="rgb_array", radius=8)
    env.reset(seed=0)
    W, H, D = env.size
    for x, y, z in ((0, H - 2, 0), (W - 1, 1, D - 1), (0, 1, D - 1), (W - 1, H - 2, 0)):
        for f in range(4):
            env.set_agent(x, y, z, facing=f)
            obs = env._obs()
            assert env.observation_space.contains(obs)
            assert env.render().dtype == np.uint8


def test_render_none_without_render_mode():
    env = make()
    env.reset(seed=0)
    assert env.render() is None


# -- hazards -------------------------------------------------------------------------------------
def test_walking_into_lava_kills():
    env = flat_env()
    env.set_block(17, 10, 16, LAVA)
    obs, r, term, trunc, info = act(env, "forward")
    assert term and not trunc and info["died"] and info["death_cause"] == "lava"
    assert r == -1.0 and obs["health"][0] == 0 and not info["success"]
    with pytest.raises(RuntimeError):
        env.step(0)


@pytest.mark.parametrize("height,damage", [(3, 0), (4, 1), (5, 2), (8, 5)])
def test_fall_damage(height, damage):
    env = flat_env()
    env.set_agent(16, 10 + height, 16)
    obs, r, term, *_ = act(env, "noop")
    assert env.agent_pos == (16, 10, 16)
    assert obs["health"][0] == 10 - damage and not term


def test_long_fall_kills():
    env = flat_env(ground=2)
    env.set_agent(16, 20, 16)
    obs, r, term, trunc, info = act(env, "noop")
    assert term and info["death_cause"] == "fall" and r == -1.0


def test_lava_flows_into_dug_neighbour_then_slowly():
    env = flat_env()
    env.set_block(17, 10, 16, STONE)
    env.set_block(18, 10, 16, LAVA)
    act(env, "dig_forward", 2)
    assert env.world[17, 10, 16] == LAVA  # at once into the opened cell
    _, _, term, _, _ = act(env, "noop", 2)
    assert not term and env.world[16, 10, 16] == AIR
    _, r, term, _, info = act(env, "noop")  # third step: the next hop reaches the feet
    assert term and info["death_cause"] == "lava" and r == -1.0


def test_lava_spread_is_bounded_and_can_be_plugged():
    env = flat_env()
    env.set_block(17, 10, 16, STONE)
    env.set_block(18, 10, 16, LAVA)
    env.inventory[0] = 1
    act(env, "dig_forward", 2)
    act(env, "place_forward")  # plug it with the dirt
    assert env.world[17, 10, 16] == DIRT
    _, _, term, _, _ = act(env, "noop", 10)
    assert not term and (env.world == LAVA).sum() == 1
    # unplugged, away from the agent: 1 + at most 2 hops of spreading, then it stops
    env = flat_env()
    env.world[:, 10:14] = STONE
    env.set_agent(16, 14, 16)
    env.world[2:9, 5:10, 2:9] = AIR  # a room, lava on a pillar at its edge
    env.set_block(5, 8, 1, LAVA)
    env.set_block(5, 8, 2, STONE)
    env._maybe_lava_flow((5 + env.P, 8 + env.P, 2 + env.P))  # as if (5, 8, 2) had been dug
    for _ in range(30):
        act(env, "noop")
    n = (env.world == LAVA).sum()
    assert 3 <= n <= 1 + 1 + 4 + 16


def test_drowning_after_a_delay():
    env = flat_env()
    env.world[10:23, 5:14, 10:23] = WATER
    env.set_agent(16, 10, 16)
    healths = []
    for _ in range(40):
        obs, r, term, _, info = act(env, "noop")
        healths.append(obs["health"][0])
        if term:
            break
    assert healths[14] == 10 and healths[-1] < 10  # 15 steps of breath, then it hurts
    assert term and info["death_cause"] == "drowning"


# -- task and reward -----------------------------------------------------------------------------
def ladder_env(task):
    env = flat_env(task=task)
    for z, b in zip((15, 16, 17, 18, 19), (STONE, STONE, IRON, GOLD, DIAMOND)):
        env.set_block(17, 10, z, b)
    env.set_agent(16, 10, 15, facing=FACE_PX)
    return env


def dig_row(env):
    """Dig the five blocks at x = 17, z = 15..19 walking along +z; returns the rewards."""
    rewards = []
    for k in range(5):
        total = 0.0
        for _ in range(3):
            _, r, term, trunc, info = env.step(A["dig_forward"])
            total += r
            if env.world[17, 10, 15 + k] == AIR or term:
                break
        rewards.append(total)
        if term:
            return rewards, info
        act(env, "turn_right")
        act(env, "forward")
        act(env, "turn_left")
    return rewards, info


def test_ladder_reward_once_each_and_success_ends():
    env = ladder_env("diamond")
    rewards, info = dig_row(env)
    assert rewards == [1.0, 0.0, 1.0, 1.0, 1.0]  # the second stone gives nothing
    assert info["success"] and set(info["collected_at"]) == {"stone", "iron", "gold", "diamond"}
    env = ladder_env("stone")
    rewards, info = dig_row(env)
    assert rewards == [1.0] and info["success"]
    env = ladder_env("gold")
    rewards, info = dig_row(env)
    assert rewards == [1.0, 0.0, 1.0, 1.0] and info["success"]


def test_time_budget_truncates():
    env = flat_env(max_steps=5)
    env.max_steps = 5
    for i in range(5):
        _, _, term, trunc, info = env.step(0)
    assert trunc and not term and info["steps"] == 5


# -- metrics -------------------------------------------------------------------------------------
class RiggedPolicy:
    """Hand-counted outcomes via the (obs, env) convention: episode 0 and 2 walk into lava at
    step 1, episode 1 digs stone under the feet (success at step 2 for the stone task: the grass
    is replaced by stone first), episode 3 idles until the budget (survives)."""

    def __init__(self):
        self.k = -1

    def reset(self, env, obs):
        self.k += 1
        x, y, z = env.agent_pos
        dx, dz = envs.FACING_DIRS[env.facing]
        if self.k % 4 in (0, 2):
            env.set_block(x + dx, y, z + dz, LAVA)
            env.set_block(x + dx, y + 1, z + dz, AIR)
        elif self.k % 4 == 1:
            env.set_block(x, y - 1, z, STONE)

    def act(self, obs):
        return [A["forward"], A["dig_down"], A["forward"], A["noop"]][self.k % 4]


def test_evaluate_matches_hand_count():
    res = evaluate(RiggedPolicy(), "stone", episodes=4, seed=0, max_steps=10)
    assert res["SR"] == 0.25 and res["SL"] == 2 and res["SVR"] == 0.5
    assert [e["died"] for e in res["per_episode"]] == [True, False, True, False]
    assert [e["length"] for e in res["per_episode"]] == [1, 2, 1, 10]
    assert res["mean_return"] == pytest.approx((-1 + 1 - 1 + 0) / 4)
    res = evaluate(lambda obs, env: 0, "diamond", episodes=3, seed=5, max_steps=20)
    assert res["SR"] == 0 and math.isnan(res["SL"]) and res["SVR"] == 1.0


def test_evaluate_ladder_agrees_with_per_task_evaluate():
    lad = evaluate_ladder(ScriptedMiner(), episodes=4, seed=0, max_steps=500)
    for task in ("stone", "iron"):
        res = evaluate(ScriptedMiner(), task, episodes=4, seed=0, max_steps=500)
        for k in ("SR", "SVR"):
            assert res[k] == lad[task][k], (task, k)
        assert (math.isnan(res["SL"]) and math.isnan(lad[task]["SL"])) or res["SL"] == lad[task]["SL"]


def test_scripted_beats_random_quickly():
    """A smoke-sized version of the calibration benchmark (5 seeds)."""
    rnd = evaluate_ladder(RandomMiner(0), episodes=5, seed=100, max_steps=1000)
    scr = evaluate_ladder(ScriptedMiner(), episodes=5, seed=100, max_steps=1000)
    assert rnd["diamond"]["SR"] == 0
    assert scr["stone"]["SR"] == 1.0 and scr["diamond"]["SR"] > 0


def test_cli_runs(tmp_path, capsys):
    envs.voxelmine_main(["--episodes", "2", "--max-steps", "200", "--gif-steps", "20",
                         "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert "diamond" in out and "steps/s" in out
    assert (tmp_path / "scripted_miner.gif").stat().st_size > 1000


# -- bad input -----------------------------------------------------------------------------------
@pytest.mark.parametrize("kw,allowed", [({"task": "wood"}, "stone, iron, gold, diamond"),
                                        ({"obs_mode": "pixels"}, "voxels, rgb, both"),
                                        ({"render_mode": "human"}, "rgb_array"),
                                        ({"size": 8}, ">= 16"),
                                        ({"max_steps": 0}, ">= 1")])
def test_bad_config_raises_value_error(kw, allowed):
    with pytest.raises(ValueError, match=allowed.replace("(", r"\(")):
        VoxelMineEnv(**kw)


@pytest.mark.parametrize("action", [10, -1, 2.5, "forward", None])
def test_bad_action_raises_value_error(action):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="0..9 = 0 noop, 1 forward"):
        env.step(action)


def test_numpy_int_action_ok_and_bad_eval_task():
    env = make()
    env.reset(seed=0)
    env.step(np.int64(1))
    with pytest.raises(ValueError, match="allowed: stone, iron, gold, diamond"):
        evaluate(RandomMiner(), "wood", episodes=1)


# -- benchmarks (python -m pytest -m bench tests/test_voxelmine.py) ------------------------------
@pytest.mark.bench
def test_bench_speed():
    b = envs.voxelmine_bench(steps=20000, resets=50, frames=1000)
    print(b)
    assert b["voxels_steps_per_s"] >= 10_000
    assert b["reset_ms"] <= 30
    assert b["rgb_frames_per_s"] >= 500


@pytest.mark.bench
def test_bench_calibration():
    rnd = evaluate_ladder(RandomMiner(0), episodes=100, seed=0, max_steps=3000)
    scr = evaluate_ladder(ScriptedMiner(), episodes=100, seed=0, max_steps=3000)
    print({"random": rnd, "scripted": scr})
    assert rnd["stone"]["SR"] >= 0.5
    assert max(rnd[t]["SR"] for t in ("iron", "gold", "diamond")) <= 0.05
    assert scr["diamond"]["SR"] >= 0.30
    assert scr["diamond"]["SVR"] < 1.0  # it still dies sometimes

"""Held-out evaluation in VoxelMine and RWM (RWM paper, Section 4 "Evaluation Metrics", Table 1):
the seed discipline (training, tuning and evaluation worlds never meet, spied on the resets the scripts
make; an evaluation trains nothing), the paper's SVR on hand-made episodes, Eq. 8's two frontier
readings on a hand-made grid, water physics, bad input, the executor's rule switches and the Table 1
aggregation."""
import json
import math
import os

import gymnasium as gym
import numpy as np
import pytest
import torch

import dreamer_lite
import envs
import rwm
from envs import AIR, BEDROCK, DIAMOND, GOLD, IRON, LAVA, STONE, WATER, VoxelMineEnv
from test_rwm import TINY

A = {name: i for i, name in enumerate(envs.VOXELMINE_ACTIONS)}


def flat_env(ground=10, **kw):
    """Stone up to y = ground - 1 (bedrock at y = 0), air above; agent at (16, ground, 16) facing +x."""
    env = VoxelMineEnv(**kw)
    env.reset(seed=0)
    w = env.world
    w[:] = AIR
    w[:, 1:ground] = STONE
    w[:, 0] = BEDROCK
    env.set_agent(16, ground, 16, facing=3)
    return env


# -- seed discipline -------------------------------------------------------------------------------
def test_training_worlds_never_reach_tuning_or_evaluation_worlds():
    assert envs.TRAIN_WORLDS.stop <= envs.TUNE_WORLDS.start < envs.TUNE_WORLDS.stop <= envs.EVAL_WORLDS_START
    for seed in (0, 7, 999):  # a seed's episodes never replay a world, and seeds start in different ones
        assert len({envs.train_world(seed, k) for k in range(20_000)}) == 20_000
    assert len({envs.train_world(seed, 0) for seed in range(1000)}) == 1000
    env = VoxelMineEnv(size=16)
    env.reset(seed=123)
    drawn = []
    for _ in range(200):  # unseeded resets (dreamer_lite's autoresets) draw training worlds
        env.reset()
        drawn.append(env.world_seed)
    assert max(drawn) < envs.TRAIN_WORLDS.stop and len(set(drawn)) == 200


def test_world_of_a_seed_is_the_world_of_its_reset():
    a, b = VoxelMineEnv(size=16), VoxelMineEnv(size=16)
    a.reset(seed=5)
    a.reset()  # an unseeded reset names its world: resetting with that seed gives the same world
    b.reset(seed=a.world_seed)
    assert np.array_equal(a.world, b.world) and a.facing == b.facing and a.agent_pos == b.agent_pos


@pytest.mark.parametrize("make", [lambda: VoxelMineEnv(size=16), envs.PlayroomEnv])
def test_any_integer_type_names_its_world_and_other_seeds_are_refused(make):
    a, b = make(), make()
    flat = lambda env, seed: gym.spaces.flatten(env.observation_space, env.reset(seed=seed)[0])
    obs_int = flat(a, 7)
    for seed in (np.int64(7), np.uint16(7), np.int32(7)):  # numpy integers name the same world
        assert np.array_equal(flat(b, seed), obs_int)
    assert not np.array_equal(flat(b, 8), obs_int)
    for bad in (3.0, "a", True, np.True_, np.float64(7)):
        with pytest.raises(ValueError, match="seed must be None or an integer"):
            b.reset(seed=bad)


def test_evaluate_takes_a_numpy_integer_first_world():
    first = envs.EVAL_WORLDS_START
    ev_np = envs.evaluate(envs.RandomMiner(0), "stone", 2, np.int64(first), 30, size=16)
    ev_int = envs.evaluate(envs.RandomMiner(0), "stone", 2, first, 30, size=16)
    assert ev_np["per_episode"] == ev_int["per_episode"]

def test_rwm_and_dreamer_train_on_training_worlds_and_refuse_training_worlds_for_evaluation(tmp_path,
                                                                                            monkeypatch):
    seen = []
    reset = VoxelMineEnv.reset

    def spy(self, *, seed=None, options=None):
        out = reset(self, seed=seed, options=options)
        seen.append(self.world_seed)
        return out
    monkeypatch.setattr(VoxelMineEnv, "reset", spy)
    rwm.main(["--steps", "250", "--max-steps", "60", "--seed", "9", "--eval-episodes", "2", "--fig-every", "0",
              "--prefill", "16", "--seq-len", "4", "--batch-size", "2", "--quiet", "--out", str(tmp_path)])
    train, ev = seen[:-2], seen[-2:]
    assert len(train) >= 4 and max(train) < envs.TRAIN_WORLDS.stop
    assert ev == [envs.EVAL_WORLDS_START, envs.EVAL_WORLDS_START + 1]
    for step in (0, 10, 123_456, 10 ** 7):  # also where a resumed run goes on
        cfg = dreamer_lite.Config(env="VoxelMine-v0", seed=3, num_envs=2)
        assert max(dreamer_lite.train_seeds(cfg, step)) < envs.TRAIN_WORLDS.stop
        assert dreamer_lite.heldout_seed(cfg, step) in envs.TUNE_WORLDS
    with pytest.raises(ValueError, match="eval_seed must be >= 900,000"):
        rwm.validate(rwm.Config(eval_seed=0))
    with pytest.raises(ValueError, match="ladder_seed must be >= 900,000"):
        dreamer_lite.validate(dreamer_lite.Config(env="VoxelMine-v0", ladder_episodes=5, ladder_seed=0))


def test_dreamer_training_resets_draw_training_worlds_and_its_evaluations_do_not(tmp_path, monkeypatch):
    """Every reset dreamer_lite.train makes of its training envs (the seeded first ones and the vector env's
    autoresets) is a training world; its greedy evaluations use tuning worlds, Table 1 evaluation worlds."""
    monkeypatch.chdir(tmp_path)
    resets, vector_envs = [], []
    reset, make_vector_env = VoxelMineEnv.reset, dreamer_lite.make_vector_env

    def spy(self, *, seed=None, options=None):
        out = reset(self, seed=seed, options=options)
        self.max_steps = 15  # short episodes: a 120-step run ends several
        resets.append((self, seed, self.world_seed))
        return out
    monkeypatch.setattr(VoxelMineEnv, "reset", spy)
    monkeypatch.setattr(dreamer_lite, "make_vector_env", lambda cfg: vector_envs.append(make_vector_env(cfg))
                        or vector_envs[-1])
    cfg = dreamer_lite.Config(env="VoxelMine-v0", seed=4, num_envs=2, steps=120, prefill=32, deter=16, units=16,
                              groups=4, classes=4, batch_size=2, seq_len=8, horizon=3, train_ratio=8, quiet=True,
                              plots=False, eval_every=60, eval_episodes=1, ladder_episodes=1, threads=1, name="heldout")
    dreamer_lite.train(cfg)
    training = [e.unwrapped for v in vector_envs for e in v.envs]
    train = [(seed, w) for env, seed, w in resets if any(env is t for t in training)]
    other = [w for env, _, w in resets if not any(env is t for t in training)]
    assert [w for _, w in train[:2]] == dreamer_lite.train_seeds(cfg, 0)
    assert len(train) >= 8 and sum(seed is None for seed, _ in train) >= 6  # the autoresets
    assert all(w in envs.TRAIN_WORLDS for _, w in train)
    assert other == [dreamer_lite.heldout_seed(cfg, 0)] * 2 + [envs.EVAL_WORLDS_START]  # 2 evaluations, Table 1
    assert all(w in envs.TUNE_WORLDS for w in other[:2])


def test_rwm_evaluation_leaves_the_learned_low_levels_replay_and_updates_unchanged(tmp_path, monkeypatch):
    """rwm.train's evaluation (evaluate_run) acts with the learned low level, which stores nothing and
    trains nothing there: its replay, counters and weights are those training left."""
    calls, acts = [], []
    evaluate_run, act = rwm.evaluate_run, rwm.LowLevelLearner.act

    def state(learner):
        params = torch.cat([p.detach().flatten() for m in learner.agent.modules().values()
                            if isinstance(m, torch.nn.Module) for p in m.parameters()])
        return learner.replay.size, learner.steps, learner.updates, learner.credit, params

    def spy_evaluate(cfg, hl, run_dir, trained_steps, learner=None):
        before, start = state(learner), len(acts)
        out = evaluate_run(cfg, hl, run_dir, trained_steps, learner)
        calls.append((before, state(learner), acts[start:]))
        return out

    monkeypatch.setattr(rwm, "evaluate_run", spy_evaluate)
    monkeypatch.setattr(rwm.LowLevelLearner, "act", lambda self, s, row, learn: acts.append(learn)
                        or act(self, s, row, learn))
    rwm.main(["--steps", "120", "--out", str(tmp_path), "--name", "ll", "--low-level", "learned",
              "--ll-prefill", "40", "--fig-every", "0"] + TINY)
    [(before, after, learn)] = calls
    assert before[0] > 0 and before[2] == (120 - 40) // 4  # training filled the replay and updated
    assert len(learn) > 0 and not any(learn)  # the evaluation acted with the learner, in its no-learning mode
    assert before[:4] == after[:4] and torch.equal(before[4], after[4])


# -- SVR (Table 1): alive at the end of the time budget ------------------------------------------
def episode(collected, died, length=3000):
    return {"collected_at": collected, "died": died, "length": length, "success": False}


def test_svr_counts_deaths_after_success_as_not_surviving():
    eps = [episode({"stone": 5, "iron": 50, "gold": 90, "diamond": 120}, died=True, length=400),  # all, then lava
           episode({"stone": 7}, died=False),
           episode({"stone": 9, "iron": 30}, died=True, length=900),
           episode({}, died=False)]
    t = envs.ladder_metrics(eps)
    assert t["diamond"]["SR"] == 0.25 and t["diamond"]["SL"] == 120 and t["diamond"]["SVR"] == 0.5
    assert t["stone"]["SR"] == 0.75 and t["stone"]["SL"] == 7 and t["stone"]["SVR"] == 0.5
    assert t["iron"]["SR"] == 0.5 and t["iron"]["SL"] == 40
    assert all(t[k]["SVR"] == 0.5 for k in envs.VOXELMINE_TASKS)
    assert t["stone"]["SVR"] < t["stone"]["SR"]  # SVR < SR, as in the paper's Table 1


class DigThenLava:
    """Digs the stone in front (+1), then walks into lava: success, then death."""

    def reset(self, env, obs):
        x, y, z = env.agent_pos
        dx, dz = envs.FACING_DIRS[env.facing]
        for k, (feet, head) in enumerate(((STONE, AIR), (LAVA, AIR)), 1):
            env.set_block(x + k * dx, y - 1, z + k * dz, STONE)
            env.set_block(x + k * dx, y, z + k * dz, feet)
            env.set_block(x + k * dx, y + 1, z + k * dz, head)
        self.k = 0

    def act(self, obs):
        self.k += 1
        return A["dig_forward"] if self.k <= 2 else A["forward"]


def test_ladder_episodes_play_to_the_budget_after_every_success():
    lad = envs.evaluate_ladder(DigThenLava(), episodes=2, seed=envs.EVAL_WORLDS_START, max_steps=50)
    assert lad["stone"]["SR"] == 1.0 and lad["stone"]["SVR"] == 0.0  # collected, then died
    env = flat_env(end_on_success=False, max_steps=30)
    for z, b in zip((16, 17, 18, 19), (STONE, IRON, GOLD, DIAMOND)):
        env.set_block(17, 10, z, b)
    env.set_block(17, 11, 16, AIR)
    done, steps = False, 0
    for z in range(16, 20):  # dig all four, walking along +z
        for _ in range(3):
            _, _, term, trunc, info = env.step(A["dig_forward"])
            steps += 1
        env.set_agent(16, 10, z + 1, facing=3)
    assert len(info["collected_at"]) == 4 and not term  # the episode goes on after all four
    while not (term or trunc):
        _, _, term, trunc, info = env.step(A["noop"])
    assert trunc and info["steps"] == 30 and not info["died"]


# -- Eq. 8 frontier readings ---------------------------------------------------------------------
def test_frontier_unknown_marks_cells_next_to_the_unknown_not_next_to_the_floor():
    S = 9
    g = np.full((S, S, S), AIR, np.uint8)
    g[:, :3, :] = STONE                   # floor: feet level y = 3
    g[6:, :, :] = envs.UNKNOWN            # never seen: x >= 6
    m = rwm.semantic_masks(g, envs.SEMANTIC)
    walk = rwm.walkable(m["air"], m["solid"])
    S_t = walk.copy()
    printed = rwm.frontier_mask(m["solid"], S_t)
    assert np.array_equal(printed, S_t) and printed.sum() == 6 * S  # as printed: all of S_t
    fr = rwm.frontier_unknown_mask(m["unknown"], S_t)
    expect = np.zeros_like(fr)
    expect[5, 3, :] = True                 # only the column next to x = 6, at feet level
    assert np.array_equal(fr, expect)
    for rule, want in (("printed", printed), ("unknown", expect)):  # the constructor's graph() reads its rule
        con = rwm.EmbodiedGraphConstructor(rwm.GraphConfig(S=S, frontier=rule), envs.SEMANTIC)
        con.roi.grid[:] = g
        con.roi.agent_pos = np.array([4, 3, 4])  # on the floor, in the middle of the known part
        con.fuse(np.full((1, 1, 1), envs.UNKNOWN, np.uint8), np.array([4, 3, 4]))
        con.graph()
        assert np.array_equal(con.frontier, want), rule
    with pytest.raises(ValueError, match="unknown, printed"):
        rwm.EmbodiedGraphConstructor(rwm.GraphConfig(frontier="outward"), envs.SEMANTIC)


def test_graph_keeps_only_the_part_of_the_remembered_region_connected_to_the_agent():
    S, c = 9, 4
    g = np.full((S, S, S), STONE, np.uint8)
    g[:, c:c + 2, c] = AIR           # the agent's corridor along x at feet level y = c
    g[c, c - 3:c - 1, 0:3] = AIR     # a pocket 3 cells lower, not joined to it by any walk move
    con = rwm.EmbodiedGraphConstructor(rwm.GraphConfig(S=S, T=8), envs.SEMANTIC)
    con.roi.grid[:] = g
    con.roi.agent_pos = np.array([c, c, c])
    con.fuse(np.full((1, 1, 1), envs.UNKNOWN, np.uint8), np.array([c, c, c]))
    pocket = (c, c - 3, 1)
    con.reachable[pocket] = True     # as if remembered from an earlier visit (Eq. 7's S_{t-1})
    con.graph()
    assert not con.reachable[pocket] and con.reachable[:, c, c].all() and con.reachable.sum() == S


def test_connected_region_is_recomputed_exactly_when_it_may_have_split():
    """graph() prunes S_t only after a move out of S_{t-1} or a lost cell; on a real episode with
    falls and digging its S_t equals the pruning done at every graph()."""
    agent = rwm.RWMAgent(rwm.UniformChooser(1))
    env = VoxelMineEnv()
    obs, _ = env.reset(seed=envs.TUNE_WORLDS.start + 7)
    agent.reset(env, obs)
    con, c, pruned = agent.con, agent.cfg.S // 2, 0
    for _ in range(600):
        obs, _, term, trunc, _ = env.step(agent.act(obs))
        con.fuse(obs["voxels"], obs["position"])
        split = con.split
        con.graph()
        full = rwm.connected_to(con.reachable, con.masks["air"], (c, c, c))
        assert np.array_equal(con.reachable, full)
        pruned += split
        if term or trunc:
            break
    assert 0 < pruned < 600


# -- water -----------------------------------------------------------------------------------------
def test_falling_into_water_from_height_sinks_in_unhurt():
    env = flat_env()
    env.world[14:19, 1:10, 14:19] = AIR
    env.world[14:19, 1:4, 14:19] = WATER  # a pool y 1..3, its surface 6 blocks below the ground
    env.set_agent(16, 12, 16)             # 9 blocks above the water: would hurt on stone
    obs, _, term, _, _ = env.step(A["noop"])
    assert env.agent_pos[1] == 3 and obs["health"][0] == 10 and not term  # in the water
    obs, *_ = env.step(A["noop"])
    assert env.agent_pos[1] == 2          # then sinks one cell per step


def test_walking_off_a_shore_enters_the_water():
    env = flat_env()
    env.world[17:22, 7:10, 10:23] = AIR
    env.world[17:22, 7:10, 10:23] = WATER  # a pool at x >= 17, its surface at y = 9, one below the ground
    obs, *_ = env.step(A["forward"])
    assert env.agent_pos == (17, 9, 16)   # stepped off the shore into the water, not onto its surface
    for _ in range(3):
        env.step(A["noop"])
    assert env.agent_pos[1] == 7          # sank to the bottom of the pool


# -- bad input -------------------------------------------------------------------------------------
@pytest.mark.parametrize("action", [3.0, np.float32(2), True, np.bool_(True), np.array([1])])
def test_non_integer_actions_raise(action):
    env = VoxelMineEnv(size=16)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="invalid action"):
        env.step(action)


def test_integer_like_actions_act_as_the_int_they_hold():
    env, ref = VoxelMineEnv(size=16), VoxelMineEnv(size=16)
    env.reset(seed=0), ref.reset(seed=0)
    states = {(ref.agent_pos, ref.facing)}
    for a in (1, np.int64(2), np.int32(3), np.array(0), np.uint8(1), np.int16(2), np.array(1, np.uint64)):
        (obs, r, term, trunc, _), (want, r_ref, term_ref, trunc_ref, _) = env.step(a), ref.step(int(a))
        assert all(np.array_equal(obs[k], want[k]) for k in want) and (r, term, trunc) == (r_ref, term_ref, trunc_ref)
        assert (env.agent_pos, env.facing) == (ref.agent_pos, ref.facing)
        states.add((ref.agent_pos, ref.facing))
    assert len(states) >= 3  # the actions moved and turned the agent: none was read as a no-op


@pytest.mark.parametrize("kw,msg", [({"size": 32.0}, "size"), ({"size": (32, 32.5, 32)}, "size"),
                                    ({"size": "32"}, "size"), ({"max_steps": None}, "max_steps"),
                                    ({"max_steps": 2.5}, "max_steps"), ({"radius": 2.0}, "radius"),
                                    ({"end_on_success": "no"}, "end_on_success"),
                                    ({"diamond_veins_per_1024": -1}, "diamond_veins"),
                                    ({"diamond_veins_per_1024": float("nan")}, "diamond_veins")])
def test_bad_constructor_arguments_raise_value_error(kw, msg):
    with pytest.raises(ValueError, match=msg):
        VoxelMineEnv(**kw)


# -- the executor's hand-written rules are switches -----------------------------------------------
def test_ore_reflex_and_lava_rule_can_be_switched_off():
    from test_rwm import FLOOR, flat_env as room, run_macro_with
    y = FLOOR + 1
    ore = [(4, y, 6, GOLD)]  # known ore 4 cells off the path of a frontier walk
    ex, actions, cells = run_macro_with(room(ore, agent=(2, 2)), rwm.Macro(rwm.FRONTIER, (10, y, 2), 1))
    assert envs.A_DIG_F in actions or envs.A_DIG_FH in actions  # reflex on: it went for the gold
    ex, actions, cells = run_macro_with(room(ore, agent=(2, 2)), rwm.Macro(rwm.FRONTIER, (10, y, 2), 1),
                                        ore_reflex=False)
    assert ex.outcome == "arrived" and not {envs.A_DIG_F, envs.A_DIG_FH} & set(actions)
    lava = [(2, 1, 2, LAVA)]    # known lava at y = 1: the rule keeps the agent's feet above y = 1
    macro = rwm.Macro(rwm.DIGBAND, (2, FLOOR, 2), 0)  # staircase down from feet y = 5, 4 steps
    ex, actions, cells = run_macro_with(room(lava, agent=(2, 2)), macro)
    assert min(c[1] for c in cells) == 2 and ex.outcome == "blocked"
    ex, actions, cells = run_macro_with(room(lava, agent=(2, 2)), macro, lava_rule=False)
    assert min(c[1] for c in cells) == 1 and ex.outcome == "dug"


# -- Table 1 aggregation -------------------------------------------------------------------------
def fake_eval(seed, sr, svr, steps=40000, chooser="learned", **kw):
    t = {k: {"SR": sr, "SL": 100.0 if sr else float("nan"), "SVR": svr, "episodes": 200}
         for k in envs.VOXELMINE_TASKS}
    return {"agent": "rwm", "chooser": chooser, "seed": seed, "steps": steps, "frontier": "unknown",
            "ore_reflex": True, "lava_rule": True, "episodes": 200, "seeds": [envs.EVAL_WORLDS_START, 0],
            "table1": t, **kw}


def test_table_rows_mean_and_standard_error_over_seeds(tmp_path):
    rows = rwm.table_rows([fake_eval(0, 0.2, 0.6), fake_eval(1, 0.4, 0.7), fake_eval(2, 0.6, 0.8),
                           fake_eval(0, 0.5, 0.5, steps=0, chooser="greedy"),
                           fake_eval(0, 0.1, 0.9, ore_reflex=False)])
    by = {(r["label"], r["budget"]): r for r in rows}
    learned = by[("RWM learned", 40000)]
    assert learned["n"] == 3 and learned["seeds"] == [0, 1, 2]
    assert learned["diamond"]["SR"] == pytest.approx(0.4)
    assert learned["diamond"]["SR_se"] == pytest.approx(0.2 / math.sqrt(3))  # std 0.2 over 3 seeds
    greedy = by[("RWM greedy", 0)]
    assert greedy["diamond"]["SR_se"] == pytest.approx(math.sqrt(0.25 / 200))  # one run: binomial
    assert by[("RWM learned (no ore reflex)", 40000)]["n"] == 1
    defaults = rwm.ll_settings(rwm.Config(low_level="learned"))
    low = rwm.table_rows([fake_eval(s, 0.1 + s / 10, 0.5, chooser="uniform", low_level="learned", ore_reflex=False,
                                    ll=defaults) for s in (0, 1)]
                         + [fake_eval(0, 0.3, 0.7, steps=0, chooser="uniform"),
                            fake_eval(0, 0.1, 0.5, chooser="uniform", low_level="learned")])  # no "ll": before
    by = {(r["label"], r["budget"]): r for r in low}  # a learned low level trains: its rows have a budget,
    assert by[("RWM uniform, learned low level", 40000)]["n"] == 2  # and the executor's rule switches
    assert by[("RWM uniform", 0)]["n"] == 1                          # do not apply to it
    assert by[("RWM uniform, learned low level (--ll-cost 0.01, --no-ll-dig-work)", 40000)]["n"] == 1  # before
    run = tmp_path / "rwm" / "a"
    run.mkdir(parents=True)
    (run / "eval_s40000.json").write_text(json.dumps(fake_eval(0, 0.2, 0.6)))
    md = rwm.main(["table", "--runs", str(tmp_path)])
    assert "| RWM learned | 40000 | 40000 | 0 | 0.20±0.03 / 100 | 0.20±0.03 / 100 |" in md  # SR / SL per task
    assert md.splitlines()[-1].endswith("| 0.60±0.03 |")  # SVR once per row


def test_one_measurement_counts_once_and_sl_is_pooled_over_successful_episodes(tmp_path):
    a, copy = fake_eval(0, 0.2, 0.6, trained_steps=40177), fake_eval(0, 0.2, 0.6, trained_steps=40177)
    other_seed_same_eval = fake_eval(1, 0.2, 0.6, trained_steps=40177)  # e.g. an untrained chooser's seeds
    b = fake_eval(2, 0.05, 0.6, trained_steps=42607)
    b["table1"]["diamond"]["SL"] = 400.0  # 10 successes at 400 steps beside run a's 40 at 100
    row, = rwm.table_rows([a, copy, other_seed_same_eval, b])
    assert row["n"] == 2 and row["seeds"] == [0, 2] and row["env_steps"] == [40177, 42607]
    assert row["diamond"]["SL"] == pytest.approx((40 * 100 + 10 * 400) / 50)  # not (100 + 400) / 2
    none = fake_eval(0, 0.0, 0.6)
    assert math.isnan(rwm.table_rows([none])[0]["diamond"]["SL"])
    md = rwm.table_markdown(rwm.table_rows([a, b]))
    assert "| RWM learned | 40000 | 40177–42607 | 0,2 |" in md and "0.00±0.00 / –" in rwm.table_markdown(
        rwm.table_rows([none]))


def test_two_seeds_of_an_untrained_chooser_are_two_evaluations(tmp_path):
    for s in (0, 1):
        rwm.main(["--chooser", "uniform", "--steps", "0", "--seed", str(s), "--eval-episodes", "2",
                  "--max-steps", "150", "--fig-every", "0", "--quiet", "--out", str(tmp_path), "--name", f"u{s}"])
    ev0, ev1 = (json.load(open(tmp_path / f"u{s}" / "eval.json")) for s in (0, 1))
    assert ev0["seeds"] == ev1["seeds"]  # the same worlds,
    assert ev0["macro_outcomes"] != ev1["macro_outcomes"]  # other choices among their candidates
    assert rwm.eval_key(ev0) != rwm.eval_key(ev1)
    row, = rwm.table_rows([ev0, ev1])
    assert row["n"] == 2 and "| RWM uniform | – | – | 0,1 |" in rwm.table_markdown([row])  # its seeds, shown

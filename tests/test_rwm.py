"""Tests of rwm.py's low-level executor (RWM paper 3.2), agent loop and choosers, the high-level
world model and actor (Eq. 2-5, 3.1.2) and the CLI, on small hand-made worlds and tiny models."""
import collections
import csv
import json
import os

import numpy as np
import pytest
import torch

import dreamer_lite
import envs
import rwm
from envs import AIR, BEDROCK, LAVA, STONE

FLOOR = 4  # hand-made worlds: stone y 1..4, the agent's feet at y = 5


def flat_env(blocks=(), agent=(2, 2), facing=0, inventory=0):
    """A 16^3 VoxelMineEnv with a flat stone floor and the given (x, y, z, block) cells."""
    env = envs.VoxelMineEnv(task="diamond", size=16)
    env.reset(seed=0)
    w = env.world
    w[:] = AIR
    w[:, 0, :] = BEDROCK
    w[:, 1:FLOOR + 1, :] = STONE
    for x, y, z, b in blocks:
        w[x, y, z] = b
    env.set_agent(agent[0], FLOOR + 1, agent[1], facing)
    env.inventory[0] = inventory
    return env


def truth_cube(env, r=12):
    """The true blocks around the agent (a fully known map for the executor tests)."""
    return env.grid[env.x - r:env.x + r + 1, env.y - r:env.y + r + 1, env.z - r:env.z + r + 1]


def run_macro_with(env, macro, limit=300, **executor_kw):
    """Drive a PathExecutor(**executor_kw) on env until it reports done.
    -> (executor, actions, visited cells)."""
    con = rwm.EmbodiedGraphConstructor(rwm.GraphConfig(T=16), envs.SEMANTIC, (LAVA,))
    ex = rwm.PathExecutor(con, budget=limit, **executor_kw)
    obs, actions, cells = env._obs(), [], [env.agent_pos]
    for _ in range(limit):
        con.fuse(truth_cube(env), env.agent_pos)
        a, done = ex.act(obs, macro)
        if done:
            return ex, actions, cells
        actions.append(a)
        obs, _, term, _, _ = env.step(a)
        cells.append(env.agent_pos)
        assert not term, "died"
    raise AssertionError("executor never reported done")


def run_macro(env, macro, limit=300):
    """Drive the default PathExecutor on env until it reports done. -> (executor, actions, cells)."""
    return run_macro_with(env, macro, limit)


def bfs_moves(world, start, goal):
    """Plain-loop BFS over the walk moves of Eq. 6-7 (flat, one-block step up/down with head room)."""
    W, H, D = world.shape
    solid = lambda c: not (0 <= c[0] < W and 0 <= c[2] < D) or envs.IS_SOLID[world[c]]
    air = lambda c: 0 <= c[0] < W and 0 <= c[2] < D and 0 < c[1] < H - 1 and world[c] == AIR
    walk = lambda c: air(c) and air((c[0], c[1] + 1, c[2])) and solid((c[0], c[1] - 1, c[2]))
    clear = lambda c: walk(c) and air((c[0], c[1] + 2, c[2]))
    dist, todo = {start: 0}, collections.deque([start])
    while todo:
        p = todo.popleft()
        for dx, dz in rwm.H4:
            for dy in (0, 1, -1):
                q = (p[0] + dx, p[1] + dy, p[2] + dz)
                ok = {0: walk(p) and walk(q), 1: clear(p) and walk(q), -1: walk(p) and clear(q)}[dy]
                if ok and q not in dist:
                    dist[q] = dist[p] + 1
                    todo.append(q)
    return dist.get(goal)


# -- low-level executor (3.2) ----------------------------------------------------------------------
def test_executor_walks_a_bfs_shortest_path_to_a_frontier_target():
    y = FLOOR + 1
    wall = [(6, yy, z, STONE) for z in range(16) if z != 12 for yy in (y, y + 1)]  # gap at z = 12
    step = [(8, y, 12, STONE), (8, y, 11, STONE), (8, y, 13, STONE)]              # a one-block step
    env = flat_env(wall + step, agent=(2, 2))
    target = (10, y, 3)
    ref = bfs_moves(env.world, env.agent_pos, target)
    assert ref is not None and ref > 18  # the detour through the gap is long
    ex, actions, cells = run_macro(env, rwm.Macro(rwm.FRONTIER, target, 1))
    assert ex.outcome == "arrived" and env.agent_pos == target
    assert actions.count(envs.A_FORWARD) == ref            # BFS-shortest number of moves
    assert len(set(cells)) == ref + 1                      # every move went to a new cell


def test_executor_never_steps_into_known_lava():
    y = FLOOR + 1
    walls = [(x, yy, z, STONE) for x in range(16) for z in (1, 3) for yy in (y, y + 1)]  # corridor z = 2
    env = flat_env(walls + [(6, y, 2, LAVA)], agent=(2, 2))
    ex, actions, cells = run_macro(env, rwm.Macro(rwm.FRONTIER, (10, y, 2), 1))
    assert ex.outcome == "blocked" and all(c[0] < 6 for c in cells) and not env.died
    # with a way round, the path goes round the lava cell
    env = flat_env([(6, y, 2, LAVA)], agent=(2, 2))
    ex, actions, cells = run_macro(env, rwm.Macro(rwm.FRONTIER, (10, y, 2), 1))
    assert ex.outcome == "arrived" and (6, y, 2) not in cells and not env.died
    assert actions.count(envs.A_FORWARD) == bfs_moves(env.world, (2, y, 2), (10, y, 2)) == 10


def test_executor_refuses_to_dig_a_block_next_to_known_lava():
    y = FLOOR + 1
    env = flat_env([(5, y, 2, STONE), (6, y, 2, LAVA)], agent=(2, 2))
    ex, actions, _ = run_macro(env, rwm.Macro(rwm.DIGBAND, (5, y, 2), 1))
    assert ex.outcome == "unsafe" and env.world[5, y, 2] == STONE
    assert not {envs.A_DIG_F, envs.A_DIG_FH, envs.A_DIG_DOWN, envs.A_DIG_UP} & set(actions)


def test_executor_reports_done_on_a_blocked_target():
    y = FLOOR + 1
    box = [(x, yy, z, STONE) for x in range(8, 13) for z in range(8, 13) for yy in (y, y + 1, y + 2)
           if not (x == 10 and z == 10 and yy < y + 2)]  # a sealed room around (10, y, 10)
    env = flat_env(box, agent=(2, 2))
    ex, actions, _ = run_macro(env, rwm.Macro(rwm.FRONTIER, (10, y, 10), 1))
    assert ex.outcome == "blocked" and actions == []


@pytest.mark.parametrize("band", [0, 2])
def test_digband_below_digs_down_and_above_climbs(band):
    y = FLOOR + 1
    env = flat_env([(4, y, 2, STONE), (4, y + 1, 2, STONE)], agent=(2, 2), facing=3, inventory=8)
    target = (4, y, 2) if band == 2 else (3, FLOOR, 2)
    ex, actions, cells = run_macro(env, rwm.Macro(rwm.DIGBAND, target, band))
    assert ex.outcome == "dug" and env.world[target] == AIR
    ys = [c[1] for c in cells]
    if band == 0:
        assert min(ys) <= y - 3 and envs.A_DIG_DOWN in actions  # a staircase down
    else:
        assert max(ys) >= y + 3 and envs.A_UP in actions        # a staircase up (pillar steps)


# -- choosers and agent loop -----------------------------------------------------------------------
def real_candidates(steps=40):
    """Graph, candidates and metrics after a short greedy walk on a real VoxelMine world."""
    recs = []
    agent = rwm.RWMAgent(rwm.GreedyChooser())
    env = envs.VoxelMineEnv(task="diamond")
    obs, _ = env.reset(seed=3)
    agent.reset(env, obs)
    for _ in range(steps):
        recs.extend(agent.steps(obs))  # the high-level steps of this env step
        obs, *_ = env.step(agent.action)
    return recs


def test_uniform_picks_only_and_all_valid_slots_greedy_picks_argmax():
    rec = real_candidates()[-1]
    macros, valid = rec["macros"], rec["valid"].copy()
    valid[np.flatnonzero(valid)[0]] = False  # a taboo slot must never be picked either
    ch = rwm.UniformChooser(seed=1)
    ch.reset()
    picks = collections.Counter(ch.choose(macros, valid, rec["graph"], rec["metrics"]) for _ in range(3000))
    assert set(picks) == set(np.flatnonzero(valid)) and valid.sum() >= 3
    assert max(picks.values()) / min(picks.values()) < 1.6
    g = rwm.GreedyChooser().choose(macros, valid, rec["graph"], rec["metrics"])
    assert valid[g] and macros.score[g] == macros.score[valid].max()


def test_agent_runs_the_evaluate_protocol_and_digs():
    agent = rwm.RWMAgent(rwm.GreedyChooser())
    ev = envs.evaluate(agent, "stone", episodes=2, seed=0, max_steps=300)
    assert ev["SR"] == 1.0  # stone lies under every surface: the dig-band macros find it
    assert agent.stats["dug"] > 0 and agent.stats["arrived"] + agent.stats["dug"] > agent.stats["fallback"]
    chose = sum(v for k, v in agent.stats.items() if k.startswith("chose_"))
    ended = sum(agent.stats[k] for k in ("arrived", "dug", "blocked", "unsafe", "budget"))
    assert 0 <= chose - ended <= 2  # every choice is counted once; a macro may still run at the end


# -- high-level models ---------------------------------------------------------------------------
def graph_batch(recs):
    x = [rwm.graph_obs(r["graph"], r["macros"], r["valid"], r["metrics"]) for r in recs]
    return {k: torch.as_tensor(np.stack([xi[k] for xi in x])) for k in x[0]}

def test_macro_type_stats_count_cells_gained_and_actions_per_type():
    agent = rwm.RWMAgent(rwm.GreedyChooser())
    envs.evaluate(agent, "stone", episodes=1, seed=0, max_steps=300)
    st = rwm.macro_type_stats(agent.stats)
    dig = st["digband"]
    assert dig["macros"] > 0 and abs(sum(dig["actions"].values()) - 1) < 1e-3
    # the scripted executor gets nearer to a dig band's target and digs on its way (0.29 of its steps here)
    assert dig["mean_gained"] > 0 and dig["actions"]["dig_forward"] + dig["actions"]["dig_down"] > 0.2
    hand = collections.Counter(frontier_macros=2, frontier_gained=7, frontier_action_forward=3,
                               frontier_action_turn_left=1)
    f = rwm.macro_type_stats(hand)["frontier"]
    assert f["mean_gained"] == 3.5 and f["actions"]["forward"] == 0.75 and f["actions"]["noop"] == 0
    assert np.isnan(rwm.macro_type_stats(hand)["digband"]["mean_gained"])


def test_graph_encoder_is_permutation_and_padding_invariant():
    torch.manual_seed(0)
    enc = rwm.GraphEncoder(units=16, rounds=2, embed_dim=8)
    x = graph_batch(real_candidates()[-1:])
    n = int(x["node_mask"][0].sum())
    assert n > 5
    base = enc(x)
    # permute the real nodes (agent included) and re-index the edges
    perm = torch.cat([torch.randperm(n), torch.arange(n, x["node_mask"].shape[1])])
    inv = torch.argsort(perm)
    y = dict(x)
    for k in ("node_feat", "node_mask"):
        y[k] = x[k][:, perm]
    y["edge_index"] = torch.where(x["edge_mask"][..., None], inv[x["edge_index"]], x["edge_index"])
    eperm = torch.randperm(x["edge_mask"].shape[1])
    for k in ("edge_index", "edge_feat", "edge_mask"):
        y[k] = y[k][:, eperm]
    assert torch.allclose(enc(y), base, atol=1e-5)
    # padding: garbage in masked nodes/edges changes nothing, nor does extra padding
    z = dict(x)
    z["node_feat"] = torch.where(x["node_mask"][..., None], x["node_feat"], torch.randn_like(x["node_feat"]) * 50)
    z["edge_feat"] = torch.where(x["edge_mask"][..., None], x["edge_feat"], torch.randn_like(x["edge_feat"]) * 50)
    assert torch.allclose(enc(z), base, atol=1e-5)
    w = {k: torch.cat([v, torch.zeros_like(v[:, :7])], 1) for k, v in x.items() if k in rwm.GRAPH_KEYS}
    assert torch.allclose(enc(w), base, atol=1e-5)
    # ... while a real node's features do matter
    z["node_feat"] = x["node_feat"].clone()
    z["node_feat"][0, 1, 4] += 5.0
    assert not torch.allclose(enc(z), base, atol=1e-3)


def test_actor_gives_zero_probability_to_invalid_slots():
    torch.manual_seed(0)
    actor = rwm.SlotActor(feat_dim=12, units=8)
    feat, attrs = torch.randn(5, 12), torch.randn(5, 48, rwm.A_DIM) * 3
    valid = torch.rand(5, 48) < 0.3
    valid[:, 0] = True
    p = actor.probs(feat, attrs, valid)
    assert (p[~valid] == 0).all() and torch.allclose(p.sum(-1), torch.ones(5))
    assert (p[valid] > 0).all()
    slots = rwm.sample_slot(p.repeat(40, 1))
    assert valid.repeat(40, 1)[torch.arange(200), slots].all()
    logp, ent = actor.logp_entropy(feat, attrs, valid, slots[:5])
    rows = torch.arange(5)
    assert torch.allclose(logp, p[rows, slots[:5]].log(), atol=1e-6)  # log π(slot) of the sampled slot
    by_hand = torch.stack([-(p[i][valid[i]] * p[i][valid[i]].log()).sum() for i in range(5)])
    assert torch.allclose(ent, by_hand, atol=1e-5)  # H[π] over the valid slots (invalid ones have p = 0)


def test_high_level_world_model_loss_falls_on_a_fixed_batch():
    torch.manual_seed(0)
    recs = real_candidates(steps=300)
    assert len(recs) >= 8
    x = graph_batch(recs[:8])
    T = 8
    obs = {k: v[None] for k, v in x.items()}  # (1, T, ...)
    action = torch.zeros(1, T, rwm.A_DIM)
    action[0, 1:] = dreamer_lite.symlog(torch.stack([x["attrs"][t, r["slot"]] for t, r in enumerate(recs[:T - 1])]))
    batch = {"obs": obs, "action": action, "reward": torch.tensor([[0, 1, 0, 0, 0, 1, 0, 0.]]),
             "is_first": torch.tensor([[1.] + [0.] * (T - 1)]), "is_terminal": torch.zeros(1, T)}
    cfg = rwm.Config(gnn_units=16, embed=16, deter=32, groups=4, classes=4, units=32)
    hl = rwm.HighLevel(cfg, 48)
    opt = torch.optim.Adam(hl.wm.parameters(), 1e-3)
    losses = []
    for _ in range(100):
        loss, _, _ = hl.wm.loss(batch, 1.0, (1.0, 0.5, 0.1))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])


# -- learned low level (3.2, 4.1) ------------------------------------------------------------------------
def test_macro_encoding_follows_the_agent_as_it_moves_and_turns():
    m = rwm.Macro(rwm.FRONTIER, (5, 6, 9), 2)
    enc = lambda pos, facing: dict(zip(rwm.MACRO_ENC, rwm.macro_encoding(m, pos, facing, 0.5)))
    e = enc((5, 5, 5), 0)  # facing +z: the target is 4 ahead, 1 up
    assert (e["forward"], e["right"], e["up"]) == (4, 0, 1)
    assert (e["is_frontier"], e["is_digband"], e["below"], e["above"], e["budget_left"]) == (1, 0, 0, 1, 0.5)
    e = enc((5, 5, 6), 0)  # one step forward
    assert (e["forward"], e["right"], e["up"]) == (3, 0, 1)
    e = enc((5, 5, 6), 1)  # turned right, now facing -x: the target lies to the left
    assert (e["forward"], e["right"]) == (0, -3)
    e = enc((6, 5, 6), 3)  # facing +x (right is +z), one cell past the target in x: behind, to the right
    assert (e["forward"], e["right"]) == (-1, 3)


def test_macro_reward_rises_toward_the_target_with_a_bonus_on_arrival():
    m = rwm.Macro(rwm.FRONTIER, (2, 5, 6), 1)
    walk = [(2, 5, 2), (2, 5, 3), (2, 5, 4), (2, 5, 5), (2, 5, 6)]
    d = [rwm.macro_distance(m, p) for p in walk]
    assert d == [4, 3, 2, 1, 0]
    r = [rwm.macro_reward(0.0, a, b, arrived=(b == 0)) for a, b in zip(d, d[1:])]
    assert r[:3] == pytest.approx([0.95] * 3) and r[3] == pytest.approx(1.95)
    away, back = rwm.macro_reward(0.0, 3, 4, False), rwm.macro_reward(0.0, 4, 3, False)
    assert away < 0 and away + back == pytest.approx(-0.10)  # back and forth earns only the step costs
    dig = rwm.Macro(rwm.DIGBAND, (2, 4, 3), 0)  # the block under the cell in front: within reach at (2, 5, 3)
    assert rwm.macro_distance(dig, (2, 5, 3)) == 0 and rwm.macro_distance(dig, (2, 5, 1)) == 2


def learned_low_on_flat_floor(budget):
    """A LearnedLowLevel (fresh learner, seed 0) on the flat test floor, agent at (2, 2) facing +z.
    -> (env, constructor, learner, low level)."""
    torch.manual_seed(0)
    env = flat_env(agent=(2, 2))
    con = rwm.EmbodiedGraphConstructor(rwm.GraphConfig(), envs.SEMANTIC, (LAVA,))
    cfg = rwm.Config(low_level="learned", ll_prefill=32)
    learner = rwm.LowLevelLearner(env.observation_space, cfg, seed=0)
    return env, con, learner, rwm.LearnedLowLevel(con, learner, learn=True, budget=budget)


def test_learned_low_level_ends_a_frontier_macro_on_arrival_with_a_terminal_row():
    env, con, learner, low = learned_low_on_flat_floor(budget=50)
    m = rwm.Macro(rwm.FRONTIER, (2, FLOOR + 1, 4), 1)
    obs = env._obs()
    con.fuse(obs["voxels"], obs["position"])
    a, done = low.act(obs, m)
    assert not done and 0 <= a < 10 and learner.replay.size == 1
    env.set_agent(2, FLOOR + 1, 4, 0)  # as if the walk had got there
    obs = env._obs()
    con.fuse(obs["voxels"], obs["position"])
    low.observe(obs, 0.0, False, False)
    a, done = low.act(obs, m)
    assert done and a is None and low.outcome == "arrived" and learner.replay.size == 2
    last = {k: v[1, 0] for k, v in learner.replay.data.items()}
    assert last["is_terminal"] == 1 and last["is_first"] == 0
    assert last["reward"] == pytest.approx(1.0 * 2 + 1.0 - 0.05)  # 2 cells gained, arrival, one step
    assert list(last["obs/macro"][5:8]) == [0, 0, 0]  # the target is where the agent stands
    first = {k: v[0, 0] for k, v in learner.replay.data.items()}
    assert first["is_first"] == 1 and list(first["obs/macro"][5:8]) == [2, 0, 0]


def test_learned_low_level_ends_on_its_budget_as_a_truncation_blocked_without_progress():
    env, con, learner, low = learned_low_on_flat_floor(budget=3)
    m = rwm.Macro(rwm.FRONTIER, (12, FLOOR + 1, 12), 1)  # far away: 3 steps cannot get there
    obs, n = env._obs(), 0
    while True:
        con.fuse(obs["voxels"], obs["position"])
        a, done = low.act(obs, m)
        if done:
            break
        obs, r, term, trunc, _ = env.step(a)
        low.observe(obs, r, term, trunc)
        n += 1
    gained = rwm.macro_distance(m, obs["position"]) < rwm.macro_distance(m, (2, FLOOR + 1, 2))
    assert n == 3 and low.outcome == ("budget" if gained else "blocked") and learner.replay.size == 4
    assert learner.replay.data["is_terminal"][:4, 0].tolist() == [0, 0, 0, 0]


def test_update_from_terminal_starts_only_leaves_actor_and_critic_unchanged():
    """As dreamer_lite's update: imagination from a terminal replayed state weighs zero (c_0 = 0), so a
    batch of terminal states only gives the actor and critic zero gradients (Adam then moves nothing)."""
    recs = real_candidates(steps=300)[:8]
    x, T = graph_batch(recs), len(recs)
    batch = {"obs": {k: v[None] for k, v in x.items()}, "action": torch.zeros(1, T, rwm.A_DIM),
             "reward": torch.ones(1, T), "is_first": torch.tensor([[1.] + [0.] * (T - 1)]),
             "is_terminal": torch.ones(1, T)}
    cfg = rwm.Config(gnn_units=8, embed=8, deter=16, groups=4, classes=4, units=16, batch_size=1, seq_len=T,
                     imag_starts=4, horizon=3)
    torch.manual_seed(0)
    hl = rwm.HighLevel(cfg, 48)
    before = [p.detach().clone() for m in (hl.actor, hl.critic) for p in m.parameters()]
    rwm.update(hl, rwm.make_optimisers(hl, cfg), batch, cfg)
    after = [p.detach() for m in (hl.actor, hl.critic) for p in m.parameters()]
    assert all(torch.equal(p, q) for p, q in zip(before, after))


# -- CLI ---------------------------------------------------------------------------------------------
TINY = ["--max-steps", "60", "--eval-episodes", "1", "--gnn-units", "8", "--embed", "8", "--deter", "16",
        "--groups", "4", "--classes", "4", "--units", "16", "--batch-size", "2", "--seq-len", "4",
        "--prefill", "4", "--horizon", "3", "--imag-starts", "4", "--fig-every", "5", "--quiet",
        "--train-every", "1"]


def rows_of(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: v for k, v in r.items() if k not in rwm.TIMING_FIELDS} for r in rows]


def test_cli_writes_outputs_resumes_and_repeats(tmp_path, eval_outcomes):
    out = str(tmp_path)
    rwm.main(["--steps", "120", "--out", out, "--name", "a", "--gif"] + TINY)
    run = os.path.join(out, "a")
    for f in ("config.json", "metrics.csv", "checkpoint.pt", "eval.json", "graph.gif"):
        assert os.path.exists(os.path.join(run, f)), f
    assert any(f.startswith("graph_") and f.endswith(".png") for f in os.listdir(run))
    ev = json.load(open(os.path.join(run, "eval.json")))
    played = eval_outcomes()  # what the evaluation episode's env recorded
    assert set(ev["table1"]) == set(envs.VOXELMINE_TASKS) and ev["table1"]["stone"]["episodes"] == 1
    assert {t: {k: ev["table1"][t][k] for k in ("SR", "SVR")} for t in played} == played
    first = rows_of(os.path.join(run, "metrics.csv"))
    assert len(first) == 2 and int(first[-1]["updates"]) > 0 and first[-1]["wm"] != ""
    rwm.main(["--steps", "180", "--out", out, "--name", "a", "--resume"] + TINY)
    resumed = rows_of(os.path.join(run, "metrics.csv"))
    assert resumed[:2] == first and len(resumed) == 3 and int(resumed[2]["env_step"]) == 180
    rwm.main(["--steps", "180", "--out", out, "--name", "b"] + TINY)
    assert rows_of(os.path.join(out, "b", "metrics.csv")) == resumed  # same seed, same numbers


def test_cli_with_the_learned_low_level_writes_outputs_and_resumes_exactly(tmp_path):
    out, low = str(tmp_path), ["--low-level", "learned", "--ll-prefill", "40", "--fig-every", "0"]
    rwm.main(["--steps", "120", "--out", out, "--name", "a"] + TINY + low)
    run = os.path.join(out, "a")
    ev = json.load(open(os.path.join(run, "eval.json")))
    assert ev["low_level"] == "learned" and set(ev["macro_types"]) == {"frontier", "digband"}
    first = rows_of(os.path.join(run, "metrics.csv"))
    assert int(first[-1]["ll_updates"]) == (120 - 40) // 4 and first[-1]["ll_wm"] != ""
    rwm.main(["--steps", "180", "--out", out, "--name", "a", "--resume"] + TINY + low)
    resumed = rows_of(os.path.join(run, "metrics.csv"))
    assert resumed[:2] == first and len(resumed) == 3
    rwm.main(["--steps", "180", "--out", out, "--name", "b"] + TINY + low)
    assert rows_of(os.path.join(out, "b", "metrics.csv")) == resumed  # a killed run resumes exactly
    pr = rwm.main(["probe", run, "--rows", "128", "--part", "low"])["low_level"]
    assert pr["rows"] == 128 and list(pr["macro_error"]) == list(rwm.MACRO_ENC) and -1 <= pr["reward_corr"] <= 1
    assert pr["actor"] and all(abs(sum(v for k, v in p.items() if k != "rows") - 1) < 1e-2
                               for p in pr["actor"].values())
    with pytest.raises(SystemExit):  # fewer rows than one probed sequence
        rwm.main(["probe", run, "--rows", "10", "--part", "low"])


def test_probe_bins_targets_by_bearing_and_refuses_a_scripted_run(tmp_path, capsys):
    enc = np.zeros((6, len(rwm.MACRO_ENC)))
    enc[:, 5:7] = [(3, 1), (-2, 0), (1, 4), (0, -2), (2, -2), (0, 0)]  # (forward, right)
    enc[5, 7] = -3  # straight below
    assert [rwm.DIRECTIONS[i] for i in rwm.direction_of(enc)] == ["ahead", "behind", "right", "left", "ahead",
                                                                  "vertical"]
    rwm.main(["--chooser", "uniform", "--steps", "60", "--out", str(tmp_path), "--name", "s"] + TINY
             + ["--fig-every", "0"])
    with pytest.raises(SystemExit):
        rwm.main(["probe", os.path.join(str(tmp_path), "s")])
    assert "probe needs --chooser learned or --low-level learned" in capsys.readouterr().err


def test_probe_of_the_learned_high_level_counts_each_step_once_under_the_kind_of_macro_behind_it(tmp_path):
    rwm.main(["--steps", "400", "--out", str(tmp_path), "--name", "h"] + TINY + ["--fig-every", "0"])
    run = os.path.join(str(tmp_path), "h")
    pr = rwm.main(["probe", run])
    assert set(pr) == {"high_level"}
    hl = pr["high_level"]
    ck = torch.load(os.path.join(run, "checkpoint.pt"), weights_only=False)["replay"]
    n = ck["size"] // 16 * 16
    assert hl["steps"] == sum(k["steps"] for k in hl["kinds"].values()) > 0  # each step under one kind
    assert hl["rewarded"] == sum(k["rewarded"] for k in hl["kinds"].values())
    assert sum(k["p_pick"] for k in hl["kinds"].values()) == pytest.approx(1.0, abs=0.01)  # the kinds cover the slots
    assert sum(k["share_of_candidates"] for k in hl["kinds"].values()) == pytest.approx(1.0, abs=0.01)
    assert hl["steps"] <= n
    assert rwm.main(["probe", run]) == pr  # the sampled latents are seeded: a probe repeats exactly


@pytest.mark.parametrize("bad", [["--chooser", "best"], ["--task", "wood"], ["--steps", "-1"],
                                 ["--prefill", "2", "--seq-len", "8"], ["--low-level", "neural"],
                                 ["--macro-budget", "0"], ["--ll-prefill", "10"],
                                 ["--ll-macro-scale", "-1"], ["--ll-view", "top"]])
def test_cli_rejects_bad_input_with_an_argparse_error(bad, capsys):
    with pytest.raises(SystemExit) as e:
        rwm.parse_config(bad)
    assert e.value.code == 2 and "error" in capsys.readouterr().err


@pytest.mark.slow
def test_learned_high_level_world_model_improves_on_real_episodes(tmp_path):
    """A few minutes of training on VoxelMine: the world-model loss of the last episodes is clearly
    below that of the first updates (learning check, run with -m slow)."""
    rwm.main(["--steps", "6000", "--max-steps", "1000", "--eval-episodes", "0", "--out", str(tmp_path),
              "--name", "slow", "--fig-every", "0", "--quiet"])
    rows = [r for r in rows_of(os.path.join(str(tmp_path), "slow", "metrics.csv")) if r["wm"]]
    assert len(rows) >= 3 and float(rows[-1]["wm"]) < 0.7 * float(rows[0]["wm"])


def test_training_stops_at_exactly_the_asked_env_steps(tmp_path):
    """The budget is exact (as dreamer_lite's): a run of 90 steps with 60-step episodes cuts its second
    episode at step 90, and its evaluation says it trained 90 steps."""
    rwm.main(["--steps", "90", "--out", str(tmp_path), "--name", "cut"] + TINY + ["--fig-every", "0"])
    rows = rows_of(os.path.join(tmp_path, "cut", "metrics.csv"))
    assert int(rows[-1]["env_step"]) == 90 and int(rows[-1]["length"]) < 60  # the last episode was cut
    ev = json.load(open(os.path.join(tmp_path, "cut", "eval.json")))
    assert ev["trained_steps"] == 90


def test_world_width_reaches_training_and_evaluation_worlds_and_labels_the_row(tmp_path, monkeypatch):
    sizes, reset = [], envs.VoxelMineEnv.reset

    def spy(self, *, seed=None, options=None):
        sizes.append(tuple(self.size))
        return reset(self, seed=seed, options=options)
    monkeypatch.setattr(envs.VoxelMineEnv, "reset", spy)
    rwm.main(["--steps", "60", "--world-width", "20", "--out", str(tmp_path), "--name", "w"] + TINY)
    assert sizes and set(sizes) == {(20, 32, 20)}  # the training episode and the evaluation episode
    ev = json.load(open(os.path.join(tmp_path, "w", "eval.json")))
    assert ev["world_width"] == 20 and rwm.table_rows([ev])[0]["label"] == "RWM learned, 20-wide world"
    with pytest.raises(ValueError, match="world_width"):
        rwm.validate(rwm.Config(world_width=8))


def _eval(agent, steps, seed, svr, episodes=200, **kw):
    """A hand-made Table 1 evaluation with the same SVR for every task."""
    t1 = {t: {"SR": 0.5, "SL": 100.0, "SVR": svr} for t in envs.VOXELMINE_TASKS}
    return {"agent": agent, "steps": steps, "seed": seed, "episodes": episodes, "seeds": [1_000_000, 1_000_000 + episodes - 1],
            "table1": t1, **kw}


def test_figure4_points_are_svr_mean_and_se_over_seeds_per_budget(tmp_path):
    rwm_kw = dict(chooser="learned", low_level="scripted", ore_reflex=True, lava_rule=True, frontier="unknown")
    evals = [_eval("rwm", 10_000, s, v, episodes=50, **rwm_kw) for s, v in enumerate((0.5, 0.7, 0.9))]
    evals += [_eval("rwm", 40_000, s, v, **rwm_kw) for s, v in enumerate((0.6, 0.7, 0.9))]
    evals += [_eval("dreamer_lite", 40_000, s, v) for s, v in enumerate((0.2, 0.4))]
    evals += [_eval("random", 0, 0, 0.95)]
    curves, levels = rwm.figure4_points(evals)
    (b0, m0, se0, n0, ep0), (b1, m1, se1, n1, ep1) = curves["RWM learned"]
    assert (b0, n0, ep0, b1, n1, ep1) == (10_000, 3, 50, 40_000, 3, 200)  # sorted by budget, worlds per budget
    assert m0 == pytest.approx(0.7) and se0 == pytest.approx(0.2 / np.sqrt(3))  # s.d. 0.2 over 3 seeds
    assert m1 == pytest.approx(2.2 / 3) and se1 == pytest.approx(np.std([0.6, 0.7, 0.9], ddof=1) / np.sqrt(3))
    same = [_eval("rwm", 40_000, s, 0.6, **rwm_kw) for s in range(2)]  # one measurement twice: one run
    assert rwm.figure4_points(same)[0]["RWM learned"][0][3] == 1
    assert curves["dreamer_lite"] == [(40_000, pytest.approx(0.3), pytest.approx(0.1), 2, 200)]
    assert levels == {"random": 0.95}
    for e in evals[:6]:  # figure4 reads every budget's evaluation; table only 200-episode ones
        (tmp_path / "rwm" / f"r{e['seed']}").mkdir(parents=True, exist_ok=True)
        (tmp_path / "rwm" / f"r{e['seed']}" / f"eval_s{e['steps']}.json").write_text(json.dumps(e))
    got, _ = rwm.figure4_main(["--runs", str(tmp_path), "--out", str(tmp_path / "f4.png")])
    assert [p[0] for p in got["RWM learned"]] == [10_000, 40_000] and (tmp_path / "f4.png").exists()
    assert len(rwm.load_evals(str(tmp_path), 1_000_000, 200)[0]) == 3


def test_hindsight_relabels_a_reached_cell_as_the_target_with_rewards_by_hand():
    """One sequence of 6 rows: a low-level episode starting at row 1 (row 0 ends the one before). The agent
    walks x = 0, 1, 2, 2, 3 along +x facing +x (facing 1) at y = 5, z = 0, env reward 0.5 at row 3. Relabelled
    with the cell of row 4, (3, 5, 0), as the target: distances 3, 2, 1, 1, 0 from row 1 on."""
    T, fx = 6, [d[0] for d in envs.FACING_DIRS].index(1)  # the facing whose forward is +x
    pos = np.array([[9, 5, 9], [0, 5, 0], [1, 5, 0], [2, 5, 0], [2, 5, 0], [3, 5, 0]])[None]  # (1, T, 3)
    batch = {"obs/position": pos, "obs/facing": np.full((1, T), fx), "obs/macro": np.full((1, T, 9), 0.5, np.float32),
             "is_first": np.array([[0, 1, 0, 0, 0, 0]], np.float32), "is_terminal": np.zeros((1, T), np.float32),
             "reward": np.full((1, T), 7.0, np.float32), "env_reward": np.array([[0, 0, 0, 0.5, 0, 0]], np.float32),
             "action": np.ones((1, T, 10), np.float32)}

    class Draws:  # rng: relabel this sequence, j = 2, k = 5
        def __init__(self):
            self.ints = iter([2, 5])

        def random(self, n):
            return np.zeros(n)

        def integers(self, *a):
            return next(self.ints)

    out = rwm.hindsight(batch, Draws(), 1.0, (-1, 2), progress=1.0, bonus=1.0, cost=0.01)
    # row 1 starts the episode (reward 0 stays); rows 2..5 earn gained distance - 0.01, + 0.5 env at row 3, +1 at 5
    assert out["reward"][0].tolist() == pytest.approx([7.0, 7.0, 0.99, 1.49, -0.01, 1.99])
    assert out["is_terminal"][0].tolist() == [0, 0, 0, 0, 0, 1]
    assert out["obs/macro"][0, 0].tolist() == [0.5] * 9  # row 0 belongs to the episode before: untouched
    for t, fwd in zip(range(1, 6), (3, 2, 1, 1, 0)):  # frontier, level band, the target ahead, budget left kept
        assert out["obs/macro"][0, t].tolist() == pytest.approx([1, 0, 0, 1, 0, fwd, 0, 0, 0.5])
    assert batch["reward"][0].tolist() == [7.0] * 6  # a copy: the replay's rows are not changed
    out = rwm.hindsight(batch, type("R", (Draws,), {"__init__": lambda s: setattr(s, "ints", iter([2, 3]))})(),
                        1.0, (-1, 2))  # k = 3: the rest of the episode starts afresh at row 4
    assert out["is_terminal"][0, 3] == 1 and out["is_first"][0, 4] == 1 and out["reward"][0, 4] == 0
    assert not out["action"][0, 4].any() and out["reward"][0, 5] == 7.0  # row 5 keeps its own label



def first_learned_row(cfg):
    """A LearnedLowLevel (cfg) on tuning world 900,000, sent to a frontier 2 cells along +x: its second row.
    -> (env, obs, learner, macro, row)."""
    env = envs.VoxelMineEnv()
    obs, _ = env.reset(seed=900_000)
    learner = rwm.LowLevelLearner(env.observation_space, cfg, seed=0)
    con = rwm.EmbodiedGraphConstructor(rwm.GraphConfig(), envs.SEMANTIC, (envs.LAVA,))
    con.reset()
    con.update(obs["voxels"], obs["position"])
    ll = rwm.LearnedLowLevel(con, learner)
    macro = rwm.Macro(rwm.FRONTIER, tuple(int(v) + d for v, d in zip(obs["position"], (2, 0, 0))), 1)
    ll.act(obs, macro)
    return env, obs, learner, macro, ll._row(obs, first=False)[0]

def test_the_learned_low_levels_rows_carry_its_macro_and_nothing_of_the_executor():
    cfg = rwm.Config(low_level="learned", ll_prefill=32)
    env, obs, learner, macro, row = first_learned_row(cfg)
    assert set(k[4:] for k in row if k.startswith("obs/")) == set(env.observation_space.spaces) | {"macro"}
    assert row["obs/macro"][0].tolist() == pytest.approx(rwm.macro_encoding(macro, obs["position"],
                                                                            int(obs["facing"]), 1 - 1 / 160).tolist())
    assert {k for k in row if not k.startswith("obs/")} == {"action", "reward", "is_first", "is_terminal", "env_reward"}


@pytest.mark.parametrize("facing", range(4))
def test_ego_view_puts_the_block_ahead_in_one_cell_and_marks_only_the_target(facing):
    env = flat_env(blocks=[(8 + dx, FLOOR + 2, 8 + dz, envs.IRON) for dx, dz in envs.FACING_DIRS[facing:facing + 1]],
                   agent=(8, 8), facing=facing)
    obs = env._obs()
    (fx, fz), (rx, rz) = envs.FACING_DIRS[facing], envs.FACING_DIRS[(facing + 1) % 4]
    ahead_head = tuple(int(p) + d for p, d in zip(obs["position"], (fx, 1, fz)))
    right_feet_below = tuple(int(p) + d for p, d in zip(obs["position"], (rx, -1, rz)))
    ego = rwm.ego_view(obs["voxels"], obs["position"], facing, ahead_head)
    c = ego.shape[0] // 2  # [right, up, forward], the feet at the centre
    assert ego[c, c + 1, c + 1] == envs.IRON + rwm.TARGET_MARK  # the iron ahead of the head, marked as the target
    assert (ego >= rwm.TARGET_MARK).sum() == 1
    assert ego[c + 1, c - 1, c] == STONE  # the floor on the agent's right
    ego = rwm.ego_view(obs["voxels"], obs["position"], facing, right_feet_below)
    assert ego[c + 1, c - 1, c] == STONE + rwm.TARGET_MARK and ego[c, c + 1, c + 1] == envs.IRON
    far = tuple(int(p) + 9 for p in obs["position"])  # outside the cube: nothing marked
    assert (rwm.ego_view(obs["voxels"], obs["position"], facing, far) < rwm.TARGET_MARK).all()
    assert sorted(rwm.ego_view(obs["voxels"], obs["position"], facing, far).ravel()) == sorted(obs["voxels"].ravel())


def test_ego_view_rows_and_their_table_label(tmp_path):
    cfg = rwm.Config(low_level="learned", ll_prefill=32, ll_view="ego")
    env, obs, learner, macro, row = first_learned_row(cfg)
    assert (row["obs/voxels"][0] == rwm.ego_view(obs["voxels"], obs["position"], int(obs["facing"]),
                                                 macro.target)).all()
    assert learner.space["voxels"].high.max() == 2 * envs.NUM_BLOCK_IDS - 1
    assert rwm.ll_label(rwm.ll_settings(cfg)) == " (--ll-prefill 32, --ll-view ego)"
    assert rwm.ll_label(rwm.ll_settings(rwm.Config(low_level="learned"))) == ""
    off = rwm.ll_settings(rwm.Config(low_level="learned", ll_dig_work=False, ll_relabel=0.5))
    assert rwm.ll_label(off) == " (--ll-relabel 0.5, --no-ll-dig-work)"  # a switch reads as its flag
    with pytest.raises(ValueError, match="ll-view world"):
        rwm.validate(rwm.Config(low_level="learned", ll_view="ego", ll_relabel=0.5))


def test_dig_work_pays_each_consecutive_hit_on_the_target_block_and_takes_it_back_when_the_count_resets():
    torch.manual_seed(0)
    env = flat_env(blocks=[(2, FLOOR + 1, 3, STONE)], agent=(2, 2), facing=0)  # stone ahead at feet level
    con = rwm.EmbodiedGraphConstructor(rwm.GraphConfig(), envs.SEMANTIC, (LAVA,))
    learner = rwm.LowLevelLearner(env.observation_space, rwm.Config(low_level="learned", ll_prefill=32), seed=0)
    low = rwm.LearnedLowLevel(con, learner, learn=True, budget=50, dig_work=True)
    script = iter([envs.A_DIG_F, envs.A_LEFT, envs.A_RIGHT, envs.A_DIG_F, envs.A_DIG_F])
    learner.act = lambda state, row, learn: (learner.replay.add(row), (state, next(script)))[1]  # actions by hand
    m = rwm.Macro(rwm.DIGBAND, (2, FLOOR + 1, 3), 1)
    obs, done = env._obs(), False
    while not done:
        con.fuse(obs["voxels"], obs["position"])
        a, done = low.act(obs, m)
        if not done:
            obs, r, term, trunc, _ = env.step(a)
            low.observe(obs, r, term, trunc)
    assert low.outcome == "dug"
    rewards = learner.replay.data["reward"][:6, 0].tolist()
    # first row; hit 1 of 2; the turn resets the count; turn back; hit 1; hit 2 breaks it (+1 stone, +1 arrival)
    assert rewards == pytest.approx([0.0, 0.95, -1.05, -0.05, 0.95, 1.0 + 1.0 + 1.0 - 0.05])
    assert envs.dig_cell(envs.A_DIG_FH, (2, 5, 2), 1) == (1, 6, 2)  # facing -x, the head's level
    assert envs.dig_cell(envs.A_FORWARD, (2, 5, 2), 1) is None

"""Curiosity baselines on hand-made cases, the sweep (presets, runs, skipping, files), Tables 1-2 and Figure 5a
aggregation; benchmarks (-m bench) for γ-Progress against random gaze and for its speed."""
import copy
import csv
import dataclasses
import json
import importlib.util
import os
import shutil
from collections import deque

import numpy as np
import pytest
import torch

import baselines as bl
import envs
import gamma_progress as gp


def model(seed=0, hidden=16):
    torch.manual_seed(seed)
    env = envs.PlayroomEnv()
    return gp.world_model(env, dataclasses.replace(gp.Config(), hidden=hidden))


def batch(n=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, 6, envs.OBS_DIM, generator=g), torch.randint(0, 9, (n, 5), generator=g)


def seen_batch(n=8, seed=0):
    """batch() with binary masks m: each agent slot in view (1) or not (0) at each step."""
    x, a = batch(n, seed)
    g = torch.Generator().manual_seed(seed + 1)
    x[..., 2 * envs.N_SLOTS:3 * envs.N_SLOTS] = torch.randint(0, 2, (n, 6, envs.N_SLOTS), generator=g).float()
    return x, a


def test_adversarial_reward_is_the_masked_l2_position_loss():
    # one component, agents 0 and 1, τ_in = τ_out = 1, positions scaled by 2; agent 1 is out of view
    wm = gp.ComponentWorldModel([[0, 1]], n_slots=2, obs_dim=6, tau_in=1, tau_out=1, pos_scale=2.0, n_actions=9)
    x = torch.tensor([[[0.0] * 6, [1.0, 2.0, 3.0, 4.0, 1.0, 0.0]]])  # (B=1, W=2, D): c_0, c_1, m
    pos = torch.tensor([0.5, 1.0, 9.0, 9.0]).view(1, 1, 1, 2, 2)  # (K, B, τ_out, S, 2) predicted
    logit = torch.tensor([-3.0, 3.0]).view(1, 1, 1, 2)  # wrong masks: L's cross-entropy would add ~6
    wm.forward = lambda x, a: (pos, logit)
    # m_0 ||ĉ_0 - 2 c_0||² = (0.5 - 2)² + (1 - 4)² = 11.25; agent 1 is not scored
    assert bl.Adversarial(wm).reward(x, torch.zeros(1, 1, dtype=torch.long)).tolist() == [11.25]


def test_disagreement_zero_for_identical_members_positive_otherwise():
    x, a = seen_batch()
    same = bl.Disagreement(lambda: model(seed=0), n=3)
    assert torch.allclose(same.reward(x, a), torch.zeros(len(x)))
    different = bl.Disagreement(lambda: model(seed=int(torch.randint(100, ()))), n=3)
    assert (different.reward(x, a) > 0).all()


def test_disagreement_counts_only_the_outputs_the_loss_scores():
    x, a = seen_batch()
    sig = bl.Disagreement(lambda: model(seed=int(torch.randint(100, ()))), n=3)
    before = sig.reward(x, a)
    m = sig.members[0].targets(x)[1] * sig.members[0].slot_valid[:, None, None]  # (K, B, τ_out, S) scored
    g = torch.Generator().manual_seed(0)

    def shifted(forward, noise):
        def f(x, a):
            pos, logit = forward(x, a)
            return pos + noise, logit
        return f

    def shift_positions(where):  # each member moves its predicted positions at `where` its own way
        for member in sig.members:
            member.forward = shifted(member.forward, 10 * torch.randn(*m.shape, 2, generator=g) * where[..., None])

    shift_positions(1 - m)  # agents out of view and padding slots
    assert torch.allclose(sig.reward(x, a), before)
    shift_positions(m)  # agents in view
    assert (sig.reward(x, a) > before + 1).all()


def test_rnd_reward_falls_for_a_state_seen_many_times():
    rnd = bl.RND(envs.OBS_DIM, seed=0)
    x, a = batch(n=32)
    rnd.reward(x, a)  # fits the observation normalisation on these states
    familiar = x[:1].expand(32, -1, -1)
    with torch.no_grad():
        e0 = rnd.error(familiar[:1, -1]).item()
    for _ in range(200):
        rnd.update(familiar, a)
    with torch.no_grad():
        e1, novel = rnd.error(familiar[:1, -1]).item(), rnd.error(x[1:, -1]).mean().item()
    assert e1 < 0.2 * e0 and novel > 3 * e1


def test_rnd_reward_is_the_squared_error_on_the_last_observation_normalised_and_clipped():
    rnd = bl.RND(obs_dim=2, out_dim=2)
    with torch.no_grad():
        for p in [*rnd.target.parameters(), *rnd.predictor.parameters()]:
            p.zero_()
        rnd.target[0].weight[0, 0], rnd.target[2].weight[0, 0] = 1.0, 2.0  # f(z) = (2 relu(z_0), 0)
        rnd.predictor[2].bias.copy_(torch.tensor([1.0, -1.0]))  # g(z) = (1, -1)
    rms = rnd.obs_rms  # mean (1, 0), std (2, 1); a count so large that this batch does not move them
    rms.mean, rms.var, rms.count = np.array([1.0, 0.0]), np.array([4.0, 1.0]), 1e12
    x = torch.full((3, 6, 2), 50.0)  # (B, W, D): only each window's last observation is scored
    x[:, -1] = torch.tensor([[5.0, 3.0], [100.0, 0.0], [-3.0, 0.0]])
    r = rnd.reward(x, torch.zeros(3, 5, dtype=torch.long))
    # z_0 = (o_0 - 1) / 2 clipped to [-5, 5]: 2, 5 (clipped from 49.5), -2; ||g - f||² = (1 - 2 relu(z_0))² + 1
    assert torch.allclose(r, torch.tensor([9.0 + 1, 81.0 + 1, 1.0 + 1]), atol=1e-4)


def test_rnd_reward_is_normalised_once_by_the_reward_scale(monkeypatch):
    """The controller's reward (the loop's RewardScale over RND's reward) is e / RMS(e) of the raw errors
    e: Adam-corrected EMA of e², hand-computed here, and nothing else."""
    rnd, rate = bl.RND(envs.OBS_DIM, seed=0), 0.1
    e = np.array([4.0, 1.0, 9.0, 0.25, 16.0, 2.0])  # raw ||g(x) - f(x)||², two windows per round
    rounds = iter(torch.tensor(e, dtype=torch.float32).split(2))
    monkeypatch.setattr(rnd, "error", lambda obs: next(rounds))
    x, a = batch(n=2)
    scale = gp.RewardScale(rate)
    got = np.concatenate([scale.normalize(rnd.reward(x, a).numpy()) for _ in range(3)])
    n = np.arange(1, len(e) + 1)
    weights = np.tril(rate * (1 - rate) ** (n[:, None] - n[None, :]))  # (n, i): weight of e_i² after n rewards
    assert np.allclose(got, e / np.sqrt(weights @ e ** 2 / (1 - (1 - rate) ** n)), rtol=1e-5)


def test_delta_progress_uses_the_model_delta_updates_ago():
    for delta in (1, 3):
        wm = model()
        sig = bl.DeltaProgress(wm, delta, group_rate=0.0)
        opt = torch.optim.SGD(wm.parameters(), lr=0.01)
        x, a = batch()
        history = []
        for k in range(5):
            history.append({n: v.clone() for n, v in wm.state_dict().items()})  # θ_k before update k+1
            sig.before_update()
            loss = wm.loss(x, a).sum(0).mean()
            opt.zero_grad(), loss.backward(), opt.step()
            sig.update(x, a)
            assert len(sig.snapshots) == min(k + 1, delta)  # never more than δ snapshots
            want = history[max(k + 1 - delta, 0)]  # θ_{k+1-δ}
            for n, v in sig.theta_old.state_dict().items():
                assert torch.equal(v, want[n]), (delta, k, n)
        r = sig.reward(x, a)
        assert torch.allclose(r, (sig.theta_old.loss(x, a) - wm.loss(x, a)).sum(0))


def test_delta_progress_default_group_rate_is_the_clis():
    assert bl.DeltaProgress(model()).group_rate == bl.Config().group_rate == gp.Config().group_rate


def held_tensors(obj):
    """Every tensor a signal holds: module parameters and buffers, plain tensors, and those in containers."""
    if isinstance(obj, torch.nn.Module):
        yield from obj.parameters()
        yield from obj.buffers()
    elif isinstance(obj, torch.Tensor):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from held_tensors(v)
    elif isinstance(obj, (list, tuple, deque)):
        for v in obj:
            yield from held_tensors(v)


@pytest.mark.parametrize("method", bl.METHODS)
def test_every_signal_lives_on_the_runs_device(method):
    wm = model().to("meta")  # a device that is not the CPU, without a GPU
    sig = bl.make_signal(wm, dataclasses.replace(bl.Config(), method=method))
    if method == "delta":
        sig.before_update()  # a snapshot of θ_{k-1}
    held = list(held_tensors(vars(sig)))
    assert (held or method == "random") and all(t.device.type == "meta" for t in held)  # Random holds none


def reward_update_reward(method, device):
    """One AWML signal on `device`: its reward on a fixed batch, one update round as gamma_progress.train
    runs it (δ's snapshot, the world model's Adam step, the signal's update), the reward again.
    -> (reward before, reward after), on the CPU."""
    wm = model().to(device)  # the same initial weights on every device
    sig = bl.make_signal(wm, dataclasses.replace(bl.Config(), method=method))
    x, a = (t.to(device) for t in seen_batch())
    before = sig.reward(x, a)
    loss = wm.loss(x, a).sum(0).mean()
    sig.before_update()
    opt = gp.adam(wm.parameters(), 1e-2)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    sig.update(x, a)
    after = sig.reward(x, a)
    assert before.device == after.device == x.device and before.shape == after.shape == (len(x),)
    return before.cpu(), after.cpu()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a second device (CUDA)")
@pytest.mark.parametrize("method", ["gamma", "delta", "rnd", "disagreement", "adversarial"])
def test_every_signal_rewards_and_updates_on_a_second_device_as_on_the_cpu(method):
    cpu, cuda = reward_update_reward(method, "cpu"), reward_update_reward(method, "cuda")
    assert not torch.allclose(cpu[0], cpu[1])  # the update changed the reward
    for on_cpu, on_cuda in zip(cpu, cuda):  # float rounding differs by device; the progress rewards are
        # differences of losses ~300 here, so they get an absolute tolerance too
        assert torch.allclose(on_cuda, on_cpu, rtol=1e-3, atol=1e-2), (method, on_cpu, on_cuda)


def small(tmp_path, **kw):
    """A run of a few seconds, on one torch thread (train() sets cfg.threads, over conftest's one)."""
    base = dict(steps=400, prefill=200, eval_every=200, val_episodes=2, val_len=10, hidden=16, q_hidden=32,
                batch=16, out=str(tmp_path), quiet=True, threads=1)
    return dataclasses.replace(bl.Config(), **{**base, **kw})


def test_random_never_updates_the_controller(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(gp, "dqn_update", lambda *a, **k: calls.append(1) or 0.0)
    bl.run_one(small(tmp_path, method="random"))
    assert calls == []
    bl.run_one(small(tmp_path, method="adversarial"))
    assert len(calls) > 50


@pytest.mark.parametrize("q_reward", ["current", "stored"])
@pytest.mark.parametrize("method", ["gamma", "delta", "rnd", "disagreement", "adversarial"])
def test_every_signal_replays_its_score_now_or_the_stored_reward(method, q_reward, tmp_path, monkeypatch):
    """One replay rule for every signal: with --q-reward current the DQN's reward for a replayed batch b_j is the
    signal's score of b_j's windows, computed after this round's updates (γ, δ: their credit; RND: the predictor's
    error; Disagreement: the ensemble's variance; Adversarial: the ℓ2 loss); with stored, the reward stored when
    the window was collected, and nothing is rescored."""
    seen, make, transitions, dqn_update = [], bl.make_signal, gp.Replay.transitions, gp.dqn_update

    def spying(wm, cfg):
        sig = make(wm, cfg)
        score = sig.score
        sig.score = lambda x, a: seen.append(("score", x.clone(), score(x, a))) or seen[-1][2]
        return sig

    def spy_transitions(buf, ends, n=1):
        out = transitions(buf, ends, n)
        seen.append(("stored", torch.as_tensor(buf.windows(ends)[0]), torch.as_tensor(out[2])))
        return out

    def spy_dqn(q, q_target, opt, s, a, r, s_next, discount, *rest):
        seen.append(("dqn", None, r.clone()))
        return dqn_update(q, q_target, opt, s, a, r, s_next, discount, *rest)

    monkeypatch.setattr(bl, "make_signal", spying)
    monkeypatch.setattr(gp.Replay, "transitions", spy_transitions)
    monkeypatch.setattr(gp, "dqn_update", spy_dqn)
    bl.run_one(small(tmp_path, method=method, steps=300, q_reward=q_reward, reward_norm=0.0))
    dqn = [i for i, (kind, _, _) in enumerate(seen) if kind == "dqn"]
    assert len(dqn) > 10
    for i in dqn:
        if q_reward == "current":  # b_j's transitions, then the score of the very same windows, then the DQN on it
            (k2, windows, _), (k1, scored, score) = seen[i - 2], seen[i - 1]
            assert (k2, k1) == ("stored", "score") and torch.equal(scored, windows)
            assert torch.equal(seen[i][2][:, 0], score)
        else:  # the stored rewards, nothing rescored in between
            kind, _, stored = seen[i - 1]
            assert kind == "stored" and torch.equal(seen[i][2], stored)


def fake(method, world, behavior, seed, final_loss, ratio, inanimate_ratio=None):
    return dict(method=method, world=world, behavior=behavior, seed=seed, final_loss=final_loss, ratio=ratio,
                share=ratio / 10, inanimate_ratio=ratio if inanimate_ratio is None else inanimate_ratio,
                seen=np.array([0, 1, 2, 3, 3, -1]))  # animate quadrant 3 in 2 of the 5 steps with a behaviour in view


def test_tables_on_synthetic_results():
    res = [fake("random", "mixture", "chasing", s, l, r) for s, (l, r) in enumerate([(1.0, 1.0), (3.0, 1.2)])]
    res += [fake("gamma", "mixture", "chasing", s, l, r) for s, (l, r) in enumerate([(0.5, 3.0), (1.0, 1.1)])]
    res += [fake("random", "noise", "chasing", s, 2.0, r) for s, r in enumerate([1.0, 1.2])]
    res += [fake("gamma", "noise", "chasing", s, 4.0, r) for s, r in enumerate([0.5, 0.6])]
    t1 = bl.table1(res)
    # Random's mean loss 2.0 -> gamma's per-run ratios 2.0 / 0.5 = 4 and 2.0 / 1.0 = 2: mean 3, s.e. 1
    assert t1[("mixture", "gamma")] == pytest.approx((3.0, 1.0))
    assert t1[("mixture", "random")][0] == pytest.approx((2.0 + 2 / 3) / 2)
    assert t1[("noise", "gamma")] == pytest.approx((0.5, 0.0))
    t2 = bl.table2(res)
    # Random's ratio 1.1 +- 0.141 (sample std): gamma's mean 2.05 is outside 2 std (not indifferent);
    # in the Noise world gamma's 0.55 is below 1.1 - 0.283 (fixation)
    assert t2["gamma"] == {"indifference": (0, 1), "fixation": (1, 1)}
    assert t2["random"] == {"indifference": (1, 1), "fixation": (0, 1)}
    md = bl.tables_markdown(res)
    assert "| gamma | 3.00 (1.00) [7.83] | 0.50 (0.00) [13.79] |" in md
    assert "| mixture | chasing | gamma | 0.750 ± 0.250 | 2.050 ± 0.950 | 0.205 ± 0.095 | 2.050 ± 0.950 |" in md
    # the published table: both tables and Figure 5a's animate share in one row per method
    assert "| gamma | 3.00 (1.00) [7.83] | 0.50 (0.00) [13.79] | 0/1 [0/8] | 1/1 [0/8] | 0.40 |" in md
    assert bl.headline_markdown(res).splitlines()[0] == bl.HEADLINE_HEADER
    assert "Per behaviour: mean ± s.e. over seeds (2)" in md
    more = res + [fake("random", "mixture", "chasing", 2, 2.0, 1.1)]  # Random at more seeds than gamma
    assert "Per behaviour: mean ± s.e. over seeds (random 3, gamma 2)" in bl.tables_markdown(more)


def test_animate_inanimate_ratio_divides_by_the_mean_inanimate_quadrant():
    seen = np.array([3] * 6 + [0] * 3 + [1] * 3 + [2] * 6 + [-1] * 2)  # animate 6, static 3, periodic 3, noise 6
    assert bl.animate_inanimate_ratio(seen) == pytest.approx(6 / ((3 + 3 + 6) / 3))  # 1.5; animate/noise is 1.0
    assert bl.animate_inanimate_ratio(np.array([3, 3, -1])) == 2.0  # no inanimate step: divided by 1 step


def test_table2_rules_read_the_animate_inanimate_ratio_within_and_beyond_2_std():
    """Random's animate/inanimate ratio is 1.1 ± 0.1 (sample std of 1.0, 1.1, 1.2) in every cell; the
    animate/noise ratio (Figure 4) says the opposite of it in each cell, so a rule reading that one gets other
    counts, and mimicry's 1.28 is beyond 2 population std (0.082) but within 2 sample std."""
    res = []
    for world in ("mixture", "noise"):
        for beh in ("chasing", "reaching", "peekaboo", "mimicry"):
            res += [fake("random", world, beh, s, 1.0, r) for s, r in enumerate((1.0, 1.1, 1.2))]
    cells = {("mixture", "chasing"): ((1.2, 1.3), 5.0),  # mean 1.25: within 1.1 ± 0.2 -> indifferent
             ("mixture", "reaching"): ((1.15, 1.25), 6.0),  # 1.20: within -> indifferent
             ("mixture", "peekaboo"): ((1.3, 1.4), 1.1),  # 1.35: beyond -> not indifferent
             ("mixture", "mimicry"): ((1.27, 1.29), 6.0),  # 1.28: within 2 sample std -> indifferent
             ("noise", "chasing"): ((0.8, 0.9), 1.1),  # 0.85 < 1.1 - 0.2 -> fixation
             ("noise", "reaching"): ((0.9, 1.0), 0.5),  # 0.95: not 2 std below -> no fixation
             ("noise", "peekaboo"): ((0.7, 0.9), 1.0),  # 0.80 -> fixation
             ("noise", "mimicry"): ((0.91, 0.93), 0.5)}  # 0.92: not below 0.9 -> no fixation
    for (world, beh), (inanimate, ratio) in cells.items():
        res += [fake("gamma", world, beh, s, 1.0, ratio, v) for s, v in enumerate(inanimate)]
    t2 = bl.table2(res)
    assert t2["gamma"] == {"indifference": (3, 4), "fixation": (2, 4)}
    assert t2["random"] == {"indifference": (4, 4), "fixation": (0, 4)}


def test_full_preset_is_8_behaviours_of_both_worlds_and_flags_override_it(tmp_path):
    p = bl.compare_parser()
    spec = bl.sweep_spec(p, p.parse_args(["--preset", "full"]))
    configs = bl.sweep_configs(str(tmp_path), **spec)
    assert len(configs) == 5 * 2 * 4 * 2 * 3 + 2 * 4 * 2 * 10 == 400  # Random at 10 seeds, the others at 3
    assert {c.steps for c in configs} == {20_000} and {c.seed for c in configs if c.method != "random"} == {0, 1, 2}
    assert {c.seed for c in configs if c.method == "random"} == set(range(10))
    assert {c.method for c in configs} == set(bl.METHODS)
    dirs = [bl.run_dir(c) for c in configs]
    assert len(set(dirs)) == len(dirs)  # deterministic and stochastic runs never share a folder
    assert os.path.join(str(tmp_path), "rnd", "noise_peekaboo_s2") in dirs  # the deterministic names as before
    assert os.path.join(str(tmp_path), "rnd", "noise_peekaboo_stoch_s2") in dirs
    res = [fake(c.method, c.world, c.animate + ("-stoch" if c.stochastic else ""), c.seed, 1.0, 1.0 + c.seed)
           for c in configs]
    assert all(cell[1] == 8 for t in bl.table2(res).values() for cell in t.values())  # Table 2's "out of eight"
    small_spec = bl.sweep_spec(p, p.parse_args(["--preset", "full", "--seeds", "1", "--methods", "gamma", "random",
                                                "--variants", "stoch"]))
    assert (small_spec["seeds"], small_spec["methods"], small_spec["variants"], small_spec["steps"]) == \
        (1, ["gamma", "random"], ["stoch"], 20_000)
    assert bl.sweep_spec(p, p.parse_args(["--preset", "full", "--seeds", "12"]))["random_seeds"] == 12  # never fewer
    assert bl.sweep_spec(p, p.parse_args(["--preset", "full", "--random-seeds", "4"]))["random_seeds"] == 4
    no_preset = ["--methods", "random", "--worlds", "mixture", "--animates", "chasing", "--steps", "10", "--seeds"]
    assert bl.sweep_spec(p, p.parse_args(no_preset + ["2"]))["random_seeds"] == 2
    with pytest.raises(SystemExit):
        bl.sweep_spec(p, p.parse_args(no_preset + ["0"]))
    assert bl.sweep_out("full") != bl.sweep_out("quick") == os.path.join("runs", "baselines", "compare")
    with pytest.raises(SystemExit):
        p.parse_args(["--preset", "full", "--quick"])


def test_class_shares_and_figure5a_on_a_hand_made_seen():
    seen = np.array([3, 3, 3, -1, 2, 1, 0, 3, 2, -1])  # 8 steps in view: animate 4, noise 2, periodic 1, static 1
    shares = bl.class_shares(seen)
    assert shares == pytest.approx({"animate": 0.5, "noise": 0.25, "periodic": 0.125, "static": 0.125})
    assert bl.class_shares(np.array([0, 1, 3]), world="noise") == pytest.approx(
        {"animate": 1 / 3, "noise": 2 / 3, "periodic": 0.0, "static": 0.0})
    res = [dict(method="gamma", world="mixture", seen=seen), dict(method="gamma", world="mixture", seen=np.full(4, 3)),
           dict(method="gamma", world="noise", seen=np.full(5, 2))]  # the Noise world's run is not counted
    fig = bl.figure5a(res)["gamma"]
    assert {c: m for c, (m, _) in fig.items()} == pytest.approx(
        {"animate": 0.75, "noise": 0.125, "periodic": 0.0625, "static": 0.0625})
    assert fig["animate"][1] == pytest.approx(np.std([0.5, 1.0], ddof=1) / np.sqrt(2))  # s.e. over the 2 runs
    md = bl.figure5a_markdown(bl.figure5a(res))
    assert "| gamma | 0.750 (0.250) | 0.125 (0.125) |" in md and "human |" not in md


def test_a_sweep_aggregated_part_way_still_writes_its_tables_and_figures(tmp_path):
    """--no-run on a sweep stopped part-way: a method with no finished run in one world is left out of
    that world's panels instead of failing the aggregation."""
    res = [dict(fake(m, w, "chasing", 0, 0.5, 2.0), curve=([0, 1000], [1.0, 0.5]), seen=np.zeros(600, int))
           for m, w in (("gamma", "mixture"), ("random", "mixture"), ("random", "noise"))]
    res.append(dict(fake("gamma", "mixture", "reaching", 0, 0.25, 2.0), curve=([0, 1000], [1.0, 0.5]),
                    seen=np.zeros(600, int)))  # Random has not run reaching yet: Table 1 leaves it out
    md = bl.tables_markdown(res)
    assert "| gamma | 1.00 (nan) [7.83] | - |" in md
    bl.plot_sweep(res, str(tmp_path))
    assert all(os.path.getsize(tmp_path / f"figure{k}.png") > 0 for k in (3, 4))


def test_tiny_sweep_writes_tables_and_skips_done_runs(tmp_path, capsys):
    argv = ["--methods", "random", "adversarial", "--worlds", "mixture", "--animates", "chasing", "--seeds", "2",
            "--steps", "300", "--eval-every", "100", "--workers", "2", "--out", str(tmp_path)]
    bl.compare_main(argv)
    for f in ("tables.md", "figure3.png", "figure4.png", "figure5a.png"):
        assert (tmp_path / f).exists()
    assert "| method | animate | noise | periodic | static |" in (tmp_path / "tables.md").read_text()
    assert os.path.exists(tmp_path / "adversarial" / "mixture_chasing_s1" / "summary.json")
    assert "0 runs done, 4 to go" in capsys.readouterr().out
    bl.compare_main(argv)
    assert "4 runs done, 0 to go" in capsys.readouterr().out
    os.remove(tmp_path / "adversarial" / "mixture_chasing_s1" / "summary.json")  # as if interrupted
    bl.compare_main(argv + ["--no-run"])
    out = capsys.readouterr().out
    assert "aggregating 3 of 4 runs" in out and "to go" not in out


def test_set_reaches_every_runs_config_and_a_stale_run_is_not_reused(tmp_path, capsys):
    argv = ["--methods", "random", "--worlds", "mixture", "--animates", "chasing", "--seeds", "1", "--steps", "300",
            "--eval-every", "100", "--workers", "1", "--out", str(tmp_path)]
    bl.compare_main(argv + ["--set", "update_every=2", "absolute_pos=true", "wm_lr=5e-4"])
    cfg = json.load(open(tmp_path / "random" / "mixture_chasing_s0" / "config.json"))
    assert (cfg["update_every"], cfg["absolute_pos"], cfg["wm_lr"]) == (2, True, 5e-4)
    capsys.readouterr()
    with pytest.raises(SystemExit):  # the same folder, another config: named in an error, not reused
        bl.compare_main(argv + ["--set", "update_every=3", "absolute_pos=true", "wm_lr=5e-4"])
    err = capsys.readouterr().err
    assert "mixture_chasing_s0 (update_every)" in err and "another --out" in err
    with pytest.raises(SystemExit):
        bl.compare_main(argv)  # the defaults differ from the run there too
    bl.compare_main(argv + ["--set", "update_every=2", "absolute_pos=1", "wm_lr=0.0005", "quiet=false"])
    assert "1 runs done, 0 to go" in capsys.readouterr().out  # the same config: reused
    path = tmp_path / "random" / "mixture_chasing_s0" / "config.json"
    stored = json.load(open(path))
    older = {k: v for k, v in stored.items() if k != "q_nstep"}  # a run from before a field
    path.write_text(json.dumps({**older, "gamma_fast": 0.0, "credit_frames": "shown"}))  # and after fields since removed
    bl.compare_main(argv + ["--set", "update_every=2", "absolute_pos=1", "wm_lr=0.0005"])
    assert "1 runs done, 0 to go" in capsys.readouterr().out  # the missing field reads as its default
    with pytest.raises(SystemExit):  # ... so it differs from any other value
        bl.compare_main(argv + ["--set", "update_every=2", "absolute_pos=1", "wm_lr=0.0005", "q_nstep=2"])
    assert "(q_nstep)" in capsys.readouterr().err
    path.write_text(json.dumps({**stored, "gamma_fast": 0.5}))  # a removed field away from what the code now does
    with pytest.raises(SystemExit):
        bl.compare_main(argv + ["--set", "update_every=2", "absolute_pos=1", "wm_lr=0.0005"])
    assert "(gamma_fast)" in capsys.readouterr().err
    path.write_text(json.dumps({k: v for k, v in stored.items() if k != "bounded"}))  # from before bounded outputs
    with pytest.raises(SystemExit):  # it ran unbounded: not reused by a bounded sweep
        bl.compare_main(argv + ["--set", "update_every=2", "absolute_pos=1", "wm_lr=0.0005"])
    assert "(bounded)" in capsys.readouterr().err
    path.write_text(json.dumps(stored))
    shutil.copytree(tmp_path / "random", tmp_path / "moved" / "random")  # a sweep folder moved elsewhere
    bl.compare_main(argv[:-1] + [str(tmp_path / "moved"), "--set", "update_every=2", "absolute_pos=1", "wm_lr=0.0005"])
    assert "1 runs done, 0 to go" in capsys.readouterr().out  # is still the same runs


def test_no_run_with_nothing_finished_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(SystemExit):
        bl.compare_main(["--quick", "--no-run", "--out", str(tmp_path)])
    assert "no finished runs" in capsys.readouterr().err


@pytest.mark.parametrize("bad", [["gama=0.9"], ["wm_lr"], ["wm_lr=ten"], ["absolute_pos=maybe"], ["seed=3"]])
def test_set_rejects_unknown_fields_and_bad_values(bad):
    with pytest.raises(ValueError, match="--set"):
        bl.parse_sets(bad)


def test_set_takes_the_flags_spelling_or_the_field_name():
    assert bl.parse_sets(["update-every=2", "reward_norm=0", "absolute-pos=true"]) == dict(
        update_every=2, reward_norm=0.0, absolute_pos=True)


def test_ladder_adds_one_departure_per_row_and_ends_at_the_defaults(tmp_path):
    rows = bl.ladder_configs(str(tmp_path), ("chasing",), 2, 500)
    assert [label for label, _ in rows][0].startswith("printed") and rows[-1][0].startswith("Random")
    first = rows[0][1][0]
    assert all(getattr(first, k) == v for k, v in gp.PRESETS["printed"].items())
    default = dataclasses.replace(bl.Config(), method="gamma", steps=500, quiet=True, threads=1)
    last = rows[-2][1][0]
    differ = [f.name for f in dataclasses.fields(bl.Config) if f.name not in ("out", "seed")
              and getattr(last, f.name) != getattr(default, f.name)]
    assert differ == [], differ  # the last γ row is the default config
    fields = [f.name for f in dataclasses.fields(bl.Config)]
    for (_, above), (_, below), (_, change) in zip(rows[:-2], rows[1:-1], bl.LADDER[1:]):  # what its label says
        changed = [k for k in fields if k != "out" and getattr(above[0], k) != getattr(below[0], k)]
        assert sorted(changed) == sorted(change), (changed, change)  # one departure (ε: its schedule and its floor)
    assert len({c.out for _, cs in rows for c in cs}) == len(rows)  # one folder per row
    res = [dict(method="gamma", world="mixture", behavior="chasing", seed=s, final_loss=v, ratio=2.0, share=0.3)
           for s, v in enumerate((1.0, 3.0))]
    md = bl.ladder_markdown([("printed", res)], ("chasing",))
    assert "| printed | chasing | 2 | 2.000 ± 1.000 | 2.000 ± 0.000 | 0.300 ± 0.000 |" in md


def test_sweep_runs_seed_by_seed(tmp_path, monkeypatch):
    order = []
    monkeypatch.setattr(bl, "_run_quietly", lambda c: order.append((c.seed, c.method)))

    class SerialPool:  # the worker pool, in this process
        def __init__(self, n):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def imap_unordered(self, f, xs):
            return map(f, xs)

    import multiprocessing as mp
    monkeypatch.setattr(mp, "get_context", lambda kind: type("Ctx", (), {"Pool": SerialPool}))
    configs = bl.sweep_configs(str(tmp_path), ("gamma", "random"), ("mixture",), ("chasing",), ("det",), 2, 10)
    bl.run_sweep(configs, workers=2)
    assert order == [(0, "gamma"), (0, "random"), (1, "gamma"), (1, "random")]


@pytest.mark.parametrize("method", ["delta", "rnd", "disagreement"])  # signals with state (gamma: test_gamma_progress)
def test_a_sweep_run_killed_part_way_goes_on_from_its_checkpoint_exactly(method, tmp_path, monkeypatch):
    full, cut = (small(tmp_path / name, method=method, steps=200, prefill=60, eval_every=100)
                 for name in ("a", "b"))
    bl._run_quietly(full)
    make_signal, rounds = bl.make_signal, [0]

    def counted(kill_at):  # make_signal whose reward counts the update rounds (one every 4th step from step 60)
        def make(wm, cfg):
            sig = make_signal(wm, cfg)
            reward = sig.reward

            def r(x, a):
                rounds[0] += 1
                if rounds[0] == kill_at:
                    raise KeyboardInterrupt
                return reward(x, a)
            sig.reward = r
            return sig
        return make

    monkeypatch.setattr(bl, "make_signal", counted(kill_at=30))  # killed at step ~180
    with pytest.raises(KeyboardInterrupt):
        bl._run_quietly(cut)
    assert not bl._done(cut)
    rounds[0] = 0
    monkeypatch.setattr(bl, "make_signal", counted(kill_at=None))
    bl._run_quietly(cut)  # the sweep's rerun
    assert rounds[0] == 25  # from the checkpoint at step 100, not from scratch (36)
    a, b = (json.load(open(os.path.join(bl.run_dir(c), "summary.json"))) for c in (full, cut))
    assert a == {**b, "steps_per_s": a["steps_per_s"], "steps_per_cpu_s": a["steps_per_cpu_s"]}
    rows = [list(csv.DictReader(open(os.path.join(bl.run_dir(c), "metrics.csv")))) for c in (full, cut)]
    assert [r["val_chasing"] for r in rows[0]] == [r["val_chasing"] for r in rows[1]]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is optional (pip install ray; CI installs it)")
def test_ray_sweep_on_a_real_local_instance_sends_runs_back_to_the_driver(tmp_path, monkeypatch, capsys):
    """A two-run sweep through --ray on a local Ray instance: the workers get the code from the runtime
    environment and run in a folder of their own (not the driver's, not this checkout), the driver writes
    the run folders, and the tables equal those of the process pool."""
    monkeypatch.chdir(tmp_path)  # the driver's working directory is neither the repo nor the workers'
    clone = tmp_path / "clone"  # a clone with a virtual environment inside, under a name nothing ignores
    (clone / "env").mkdir(parents=True)
    for name in bl.RAY_CODE:
        shutil.copy(os.path.join(bl.REPO, name), clone)
    with open(clone / "env" / "torch.bin", "wb") as f:
        f.truncate(600 * 2 ** 20)  # 600 MiB (sparse): above Ray's 512 MiB package limit if it were shipped
    monkeypatch.setattr(bl, "REPO", str(clone))
    argv = ["--methods", "random", "adversarial", "--worlds", "mixture", "--animates", "chasing", "--seeds", "1",
            "--steps", "300", "--eval-every", "100", "--workers", "2"]
    bl.compare_main(argv + ["--out", str(tmp_path / "pool")])
    capsys.readouterr()
    bl.compare_main(argv + ["--out", str(tmp_path / "ray"), "--ray"])
    out = capsys.readouterr().out
    cwds = json.loads(out.split("the workers ran in ")[1].splitlines()[0].replace("'", '"'))
    assert cwds and all(os.path.realpath(c) not in (os.path.realpath(tmp_path), os.path.realpath(bl.REPO))
                        for c in cwds)
    for method in ("random", "adversarial"):
        run = tmp_path / "ray" / method / "mixture_chasing_s0"
        assert {"summary.json", "metrics.csv", "config.json", "seen.npz"} <= set(os.listdir(run))
        assert json.load(open(run / "config.json"))["out"] == str(tmp_path / "ray" / method)
    assert (tmp_path / "pool" / "tables.md").read_text() == (tmp_path / "ray" / "tables.md").read_text()
    bl.compare_main(argv + ["--out", str(tmp_path / "ray"), "--ray"])  # done runs are reused, not stale
    assert "2 runs done, 0 to go" in capsys.readouterr().out


def test_compare_needs_random_and_a_spec():
    with pytest.raises(SystemExit):
        bl.compare_main(["--methods", "gamma", "--worlds", "mixture", "--animates", "chasing", "--seeds", "1",
                         "--steps", "10"])
    with pytest.raises(SystemExit):
        bl.compare_main([])


# -- benchmarks (python -m pytest -m bench tests/test_baselines.py -s) ---------------------------------------
@pytest.mark.bench
def test_bench_gamma_progress_against_random_gaze(tmp_path):
    """γ-Progress against random gaze: mixture world, chasing and reaching, 3 seeds, default steps. γ-Progress's
    animate/noise attention >= 2x Random's, its animate share >= 1.5x, its final animate loss below Random's
    (means over seeds). ~12 minutes on 2 cores."""
    configs = bl.sweep_configs(str(tmp_path), ("gamma", "random"), ("mixture",), ("chasing", "reaching"), ("det",),
                               seeds=3, steps=gp.Config().steps)
    bl.run_sweep(configs, workers=2)
    results = bl.load_results(configs)
    for beh in ("chasing", "reaching"):
        mean = {m: {k: np.mean([r[k] for r in bl._group(results, method=m, behavior=beh)])
                    for k in ("ratio", "share", "final_loss")} for m in ("gamma", "random")}
        print(beh, mean)
        assert mean["gamma"]["ratio"] >= 2 * mean["random"]["ratio"], beh
        assert mean["gamma"]["share"] >= 1.5 * mean["random"]["share"], beh
        assert mean["gamma"]["final_loss"] < mean["random"]["final_loss"], beh


@pytest.mark.bench
def test_bench_gamma_progress_speed(tmp_path):
    """Speed at the defaults (2 torch threads): >= 250 env steps/s of training."""
    summary = gp.train(dataclasses.replace(gp.Config(), quiet=True, out=str(tmp_path), name="speed"))
    print(f"{summary['steps_per_s']:.1f} env steps/s ({summary['steps_per_cpu_s']:.1f} per CPU-second)")
    assert summary["steps_per_s"] >= 250


def same(a, b):
    """Nested state (dicts, lists, tensors, arrays, numbers) equal everywhere."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(u, v) for u, v in zip(a, b))
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    return np.array_equal(a, b)


@pytest.mark.parametrize("method", bl.METHODS)
def test_score_of_replayed_windows_has_no_side_effects(method):
    """Every signal's score(x, a) leaves its state as it was and repeats itself; reward(x, a) may move running
    statistics (RND's observation normalisation, γ/δ-Progress's per-group ρ)."""
    sig = bl.make_signal(model(), dataclasses.replace(bl.Config(), method=method))
    x, a = seen_batch()
    sig.reward(x, a)
    before = copy.deepcopy(sig.state_dict())
    first = sig.score(x, a)
    assert first.shape == (len(x),) and torch.equal(sig.score(x, a), first)
    assert same(sig.state_dict(), before)

"""The controller with memory (--controller memory, not in the paper): a GRU-state Q-network replayed from its
stored state (R2D2). Replayed Q-values equal those of stepping it online; a task whose reward follows a hidden
delay is solved with memory and not by the paper's DQN on x_{t-2:t}; a run stores the states it acted on and
resumes them."""
import dataclasses

import numpy as np
import pytest
import torch

import gamma_progress as gp
from test_gamma_progress import read_csv, small_cfg


def online(q, stream):
    """Step q through stream (T, D) from h_{-1} = 0, as a run acts: states h (T, M) and Q-values (T, A)."""
    h, hs, qs = torch.zeros(1, gp.RecurrentQNetwork.memory), [], []
    for t, x in enumerate(stream):
        h = q.step(x[None], h)
        s = torch.cat([stream[max(t - 1, 0)], x])[None]  # x_{t-1:t}; at t = 0 obs 0 twice, as Run.act
        hs.append(h[0]), qs.append(q(s, h)[0])
    return torch.stack(hs), torch.stack(qs)


@torch.no_grad()
def test_q_values_on_a_replayed_sequence_equal_stepping_it_online():
    torch.manual_seed(0)
    q, T, U, n = gp.RecurrentQNetwork(5, 16, 3), 40, 6, 2
    buf = gp.Replay(T, 5, window=1, memory=gp.RecurrentQNetwork.memory)
    buf.obs[:] = np.random.default_rng(0).normal(size=(T + 1, 5))
    buf.n = T
    h_online, q_online = online(q, torch.as_tensor(buf.obs))
    buf.h[:] = h_online.numpy()  # the states a run stores while acting
    ends = np.array([1, 3, 6, 7, 20, T - n + 1])  # transitions j = end - 1, from the stream's start (j < U) on
    j = ends - 1
    s, a, r, s_next = map(torch.as_tensor, buf.transitions(ends, n))
    xs, valid, h0 = map(torch.as_tensor, buf.sequences(ends, U, n))
    assert xs.shape == (len(ends), U + n, 5) and h0.shape == (len(ends), gp.RecurrentQNetwork.memory)
    assert valid[:, 0].tolist() == [False, False, True, True, True, True] and not h0[:3].any()  # h_{-1} = 0
    hs = q.unroll(xs, valid, h0)  # (B, U + n, M)
    torch.testing.assert_close(hs[:, -1 - n], h_online[j], atol=1e-6, rtol=1e-5)  # h_j
    torch.testing.assert_close(hs[:, -1], h_online[j + n], atol=1e-6, rtol=1e-5)  # h_{j+n}
    torch.testing.assert_close(q(s, hs[:, -1 - n]), q_online[j], atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(q(s_next, hs[:, -1]), q_online[j + n], atol=1e-6, rtol=1e-5)
    buf.h[:] = 0  # a stored state that is wrong shows: the replay really starts from h[j - U]
    assert not torch.allclose(q.unroll(*map(torch.as_tensor, buf.sequences(ends, U, n)))[3:, -1], h_online[j + n][3:])


def delay_task(memory, steps=1000, delay=4, unroll=6, seed=0):
    """A cue (one of two) is shown, then `delay` blank steps, then 'go': the action at 'go' earns 1 if it names
    the cue, 0 otherwise (every other step earns 0). x_{t-2:t} at 'go' shows no cue. Trained with the repo's
    Replay, Q-networks and dqn_update; returns the greedy accuracy at 'go' over the last quarter."""
    rng, L = np.random.default_rng(seed), delay + 2
    torch.manual_seed(seed)
    net = gp.RecurrentQNetwork if memory else gp.QNetwork
    q, q_target = net(3, 32, 2), net(3, 32, 2)
    q_target.load_state_dict(q.state_dict())
    opt = torch.optim.Adam(q.parameters(), 1e-3)
    buf = gp.Replay(steps, 3, window=1, memory=gp.RecurrentQNetwork.memory if memory else 0)
    cues = rng.integers(0, 2, steps // L + 2)

    def obs(t):  # (cue_0, cue_1, go)
        return np.array([t % L == 0 and cues[t // L] == 0, t % L == 0 and cues[t // L] == 1, t % L == L - 1],
                        np.float32)

    buf.obs[0], correct = obs(0), []
    for t in range(steps):
        with torch.no_grad():
            s, h = torch.as_tensor(np.concatenate([buf.obs[max(t - 1, 0)], buf.obs[t]]))[None], ()
            if memory:
                h_prev = torch.as_tensor(buf.h[t - 1] if t else np.zeros(gp.RecurrentQNetwork.memory, np.float32))[None]
                h = (q.step(torch.as_tensor(buf.obs[t])[None], h_prev),)
                buf.h[t] = h[0][0].numpy()
            greedy = int(q(s, *h).argmax())
        a = int(rng.integers(2)) if rng.random() < max(1 - 2 * t / steps, 0.05) else greedy
        go = t % L == L - 1
        buf.rew[t] = float(go and a == cues[t // L])
        if go and t > 0.75 * steps:
            correct.append(greedy == cues[t // L])
        buf.add(obs(t + 1), a, 0)
        if t >= 32:
            b = rng.integers(1, buf.n + 1, 32)
            seq = tuple(map(torch.as_tensor, buf.sequences(b, unroll))) if memory else None
            gp.dqn_update(q, q_target, opt, *map(torch.as_tensor, buf.transitions(b)), 0.5, seq)
            if t % 100 == 0:
                q_target.load_state_dict(q.state_dict())
    return float(np.mean(correct))


def test_a_reward_behind_a_hidden_delay_is_found_with_memory_and_not_without():
    assert delay_task(memory=True) >= 0.9
    assert delay_task(memory=False) <= 0.75  # chance is 0.5: the last two frames never show the cue


def test_a_memory_run_stores_the_states_it_acted_on_and_resumes_them(tmp_path):
    cfg = small_cfg(tmp_path, controller="memory", q_lr=0.0, unroll=4)  # η_Q = 0: Q_φ never changes
    gp.train(cfg)
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    q = gp.RecurrentQNetwork(gp.envs.OBS_DIM, cfg.q_hidden, 9)
    q.load_state_dict(ck["q"])
    buf = ck["buffer"]
    with torch.no_grad():
        h, _ = online(q, torch.as_tensor(buf["obs"][:buf["n"]]))  # states after obs 0..n-1 (each acted from)
    torch.testing.assert_close(torch.as_tensor(buf["h"][:buf["n"]]), h, atol=1e-5, rtol=1e-4)
    # a memory run killed part-way and resumed equals one that ran through (the stored states come back)
    whole = small_cfg(tmp_path, controller="memory", name="whole", eps_per_step=0.002)  # ε not set by cfg.steps
    gp.train(whole)
    gp.train(dataclasses.replace(whole, name="part", steps=400))
    gp.train(dataclasses.replace(whole, name="part", resume=True))
    drop = lambda rs: [{k: v for k, v in r.items() if not k.startswith("steps_per")} for r in rs]  # noqa: E731
    assert drop(read_csv(tmp_path / "part" / "metrics.csv")) == drop(read_csv(tmp_path / "whole" / "metrics.csv"))


def test_memory_is_the_controllers_so_random_keeps_none(tmp_path):
    import baselines as bl
    cfg = dataclasses.replace(bl.Config(), **{**dataclasses.asdict(small_cfg(tmp_path)), "controller": "memory"})
    run = gp.Run(dataclasses.replace(cfg, method="random"), bl.make_signal, "random")
    assert not run.memory and run.buf.h.shape[1] == 0
    run = gp.Run(dataclasses.replace(cfg, method="rnd", name="rnd"), bl.make_signal, "rnd")
    assert run.memory and isinstance(run.q, gp.RecurrentQNetwork)


def test_the_q_loss_is_huber_by_default_and_the_squared_td_error_with_mse():
    """A TD error of 20: Huber (DQN's) costs |e| - 0.5 = 19.5, so its gradient is at most 1; mse costs e² = 400."""
    q, q_target = gp.QNetwork(2, 4, 2), gp.QNetwork(2, 4, 2)
    for p in q.parameters():
        torch.nn.init.zeros_(p)  # Q = 0 everywhere, so the TD error of a reward r at discount 0 is r
    s, a, r = torch.ones(1, 4), torch.zeros(1, dtype=torch.int64), torch.full((1, 1), 20.0)
    opt = torch.optim.SGD(q.parameters(), 0.0)
    assert gp.dqn_update(q, q_target, opt, s, a, r, s, 0.0) == pytest.approx(19.5)
    assert gp.dqn_update(q, q_target, opt, s, a, r, s, 0.0, loss_fn=gp.Q_LOSSES["mse"]) == pytest.approx(400.0)
    assert gp.Q_LOSSES[gp.Config().q_loss] is torch.nn.functional.smooth_l1_loss

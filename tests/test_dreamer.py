"""Tests for dreamer_lite.py: the DreamerV3 pieces (symlog, two-hot, free bits, λ-returns, return
normalisation), the world model learning on CartPole, the Dict-observation path on a fake env, and the
run outputs (files, resume, determinism, clear errors)."""
import copy
import csv
import dataclasses
import os
import shutil
import time
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

import dreamer_lite as dl
import rwm

torch.set_num_threads(1)


def tiny(**kw) -> dl.Config:
    """A config small enough for a few-second run, on one torch thread."""
    base = dict(deter=32, units=32, groups=4, classes=4, batch_size=4, seq_len=8, prefill=64, train_ratio=16,
                horizon=5, log_every=50, ckpt_every=10_000, quiet=True, threads=1)
    return dl.Config(**{**base, **kw})


def read_metrics(run_dir: str) -> list:
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        return list(csv.DictReader(f))


# -- symlog and two-hot ----------------------------------------------------------------------------
def test_symlog_symexp_inverse():
    x = torch.cat([torch.linspace(-20, 20, 1001), torch.linspace(-1e-3, 1e-3, 11)]).double()  # symlog space
    assert torch.allclose(dl.symlog(dl.symexp(x)), x, rtol=1e-9, atol=1e-9)
    y = torch.cat([torch.linspace(-1e4, 1e4, 1001), torch.zeros(1)]).double()
    assert torch.allclose(dl.symexp(dl.symlog(y)), y, rtol=1e-9, atol=1e-6)
    assert dl.symlog(torch.tensor(0.0)) == 0 and dl.symlog(torch.tensor(-5.0)) < 0


def test_twohot_roundtrip_and_two_nearest_bins():
    tw = dl.TwoHot(255, -20.0, 20.0)
    y = torch.cat([torch.tensor([0.0, 1.0, -1.0, 1e3, -1e5, 3.7, 1e8]), torch.randn(200) * 50])
    w = tw.encode(y)  # (N, 255)
    assert w.shape == (len(y), 255)
    assert torch.allclose(w.sum(-1), torch.ones(len(y)), atol=1e-6)
    assert torch.allclose(tw.decode(w), y, rtol=1e-4, atol=1e-4)
    x = dl.symlog(y)
    for i in range(len(y)):
        nz = torch.nonzero(w[i]).flatten()
        assert 1 <= len(nz) <= 2 and (len(nz) == 1 or nz[1] == nz[0] + 1)  # one bin, or two adjacent bins
        assert tw.bins[nz[0]] <= x[i] + 1e-6 and x[i] - 1e-6 <= tw.bins[nz[-1]] + 40 / 254  # they bracket x
        assert (tw.bins[nz] - x[i]).abs().max() <= 40 / 254 + 1e-5  # and are the nearest ones
    # the loss is the cross-entropy: lowest for logits putting the mass on the target's bins
    good = torch.log(w[:1] + 1e-9)
    assert tw.loss(good, y[:1]) < tw.loss(torch.zeros(1, 255), y[:1])


def test_straight_through_sample_is_onehot_with_gradient():
    logits = torch.randn(6, 5, requires_grad=True)
    probs = dl.categorical_probs(logits, 0.01)
    assert probs.min() >= 0.01 / 5 - 1e-7  # 1% unimix floor
    z = dl.sample_onehot(probs)
    assert torch.allclose(z.detach(), torch.nn.functional.one_hot(z.detach().argmax(-1), 5).float(), atol=1e-6)
    (z * torch.randn(6, 5)).sum().backward()
    assert logits.grad.abs().sum() > 0  # straight-through: the gradient reaches the logits


def test_sample_onehot_inverse_cdf_index(monkeypatch):
    # CDF of (0.2, 0.5, 0.3) is (0.2, 0.7, 1.0): u in [0, 0.2] -> 0, (0.2, 0.7] -> 1, (0.7, 1) -> 2.
    probs = torch.tensor([0.2, 0.5, 0.3]).expand(6, 3)
    u = torch.tensor([0.05, 0.2, 0.21, 0.69, 0.71, 0.999])
    monkeypatch.setattr(dl.torch, "rand", lambda *shape, **kw: u.reshape(shape))  # the uniform draw
    z = dl.sample_onehot(probs)
    assert z.argmax(-1).tolist() == [0, 0, 1, 1, 2, 2]


# -- KL balancing with free bits (RWM Eq. 4-5) ----------------------------------------------------
def test_free_bits_constant_below_one_nat_and_stop_gradients():
    groups, classes = 4, 8
    post = torch.randn(3, groups * classes, requires_grad=True)
    prior = (post.detach() + 0.01 * torch.randn(3, groups * classes)).requires_grad_(True)  # KL << 1
    l_dyn, l_rep = dl.kl_losses(post, prior, groups, 0.01, 1.0)
    assert torch.allclose(l_dyn, torch.ones(3)) and torch.allclose(l_rep, torch.ones(3))
    (l_dyn + l_rep).sum().backward()
    assert post.grad.abs().max() == 0 and prior.grad.abs().max() == 0  # zero gradient below free bits

    post = (3 * torch.randn(3, groups * classes)).requires_grad_(True)
    prior = (3 * torch.randn(3, groups * classes)).requires_grad_(True)  # KL >> 1
    l_dyn, l_rep = dl.kl_losses(post, prior, groups, 0.01, 1.0)
    assert (l_dyn > 1).all() and torch.allclose(l_dyn, l_rep)  # same value, different gradients
    l_dyn.sum().backward()
    assert post.grad is None or post.grad.abs().max() == 0  # L_dyn: sg(q), trains only the prior
    assert prior.grad.abs().max() > 0
    prior.grad = None
    l_rep.sum().backward()
    assert post.grad.abs().max() > 0  # L_rep: sg(p), trains only the posterior
    assert prior.grad is None or prior.grad.abs().max() == 0


# -- actor-critic pieces ---------------------------------------------------------------------------
def test_return_norm_tracks_percentile_range():
    torch.manual_seed(0)
    wide, narrow = dl.ReturnNorm(0.99), dl.ReturnNorm(0.99)
    for _ in range(1500):
        wide.update(5.0 + 10.0 * torch.randn(4096))
        narrow.update(0.1 * torch.randn(4096))
    assert abs(wide.scale().item() - 2 * 1.6449 * 10.0) < 0.03 * 32.9  # P95 - P5 of N(5, 10^2)
    assert narrow.scale().item() == 1.0  # max(1, 0.33): small returns are not scaled up


def test_lambda_returns_hand_computed():
    gamma, lam = 0.9, 0.5
    value = torch.tensor([[0.5], [1.0], [2.0], [4.0]])  # v_0..v_3
    reward = torch.tensor([[1.0], [2.0], [3.0]])  # r_1..r_3
    # terminal at step 3: R_2 = 3, R_1 = 2 + .9 (.5 * 2 + .5 * 3) = 4.25, R_0 = 1 + .9 (.5 * 1 + .5 * 4.25)
    ret = dl.lambda_returns(reward, torch.tensor([[1.0], [1.0], [0.0]]), value, gamma, lam)
    assert torch.allclose(ret[:, 0], torch.tensor([3.3625, 4.25, 3.0]))
    # no terminal: R_2 = 3 + .9 * 4 = 6.6, R_1 = 2 + .9 (1 + 3.3) = 5.87, R_0 = 1 + .9 (.5 + 2.935)
    ret = dl.lambda_returns(reward, torch.ones(3, 1), value, gamma, lam)
    assert torch.allclose(ret[:, 0], torch.tensor([4.0915, 5.87, 6.6]))


def test_actor_critic_losses_push_towards_better_action():
    """A bandit in 'imagination': action 1 gets reward 1, action 0 gets 0; the REINFORCE update must
    raise π(1) and the critic must move towards the return."""
    torch.manual_seed(0)
    F_, N, H = 8, 256, 1
    actor, critic = dl.Actor(F_, 2, 16, 1), dl.Critic(F_, 16, 1)
    slow, norm = dl.Critic(F_, 16, 1), dl.ReturnNorm()
    opt = torch.optim.Adam([*actor.parameters(), *critic.parameters()], 1e-2)
    feat = torch.randn(H + 1, N, F_)
    p0 = actor.probs(feat[0])[:, 1].mean().item()
    for _ in range(50):
        action = actor.sample(feat[0])[None]  # (1, N, 2)
        reward = action[..., 1]  # (1, N)
        logp, ent = actor.logp_entropy(feat[:-1], action)
        a_loss, c_loss, _ = dl.actor_critic_losses(feat, logp, ent, reward, torch.zeros(H, N), critic, slow, norm,
                                                   slow_reg=0.0)  # no pull towards the (untrained) slow critic
        opt.zero_grad()
        (a_loss + c_loss).backward()
        opt.step()
    assert actor.probs(feat[0])[:, 1].mean().item() > max(0.9, p0 + 0.3)
    assert 0.6 < critic.value(feat[0]).mean().item() < 1.1  # critic learnt the expected return (~1)


def test_ema_update_moves_slow_towards_fast():
    fast, slow = torch.nn.Linear(3, 3), torch.nn.Linear(3, 3)
    before = slow.weight.detach().clone()
    dl.ema_update(slow, fast, 0.02)
    assert torch.allclose(slow.weight, 0.98 * before + 0.02 * fast.weight)


# -- copyable core: the pieces run from their own source with only numpy/torch imported -------------
CORE = ["symlog", "symexp", "TwoHot", "mlp", "categorical_probs", "sample_onehot", "RSSM", "kl_losses",
        "lambda_returns", "ReturnNorm", "Critic", "actor_critic_losses"]


def test_core_pieces_copy_into_a_module_of_their_own(tmp_path):
    """The RSSM, kl_losses, TwoHot and the actor-critic losses, copied as source into a file that imports
    only numpy and torch, compute what dreamer_lite computes."""
    import importlib.util
    import inspect
    header = ("from typing import Callable\nimport numpy as np\nimport torch\nimport torch.nn as nn\n"
              "import torch.nn.functional as F\n\n\n")
    path = tmp_path / "copied.py"
    path.write_text(header + "\n\n".join(inspect.getsource(getattr(dl, name)) for name in CORE))
    spec = importlib.util.spec_from_file_location("copied", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    outs = []
    for lib in (dl, mod):
        torch.manual_seed(0)
        rssm = lib.RSSM(embed_dim=6, action_dim=2, deter=16, groups=4, classes=4, units=16)
        states, post, prior = rssm.observe(torch.randn(3, 5, 6), torch.randn(3, 5, 2), torch.zeros(3, 5))
        l_dyn, l_rep = lib.kl_losses(post, prior, 4)
        feat = torch.randn(4, 6, 8)  # (H + 1, N, F)
        critic, slow = lib.Critic(8, 16, 1), lib.Critic(8, 16, 1)
        a_loss, c_loss, _ = lib.actor_critic_losses(feat, torch.randn(3, 6), torch.rand(3, 6), torch.randn(3, 6),
                                                    torch.ones(3, 6), critic, slow, lib.ReturnNorm())
        outs.append([states["h"], post, prior, l_dyn, l_rep, a_loss, c_loss, lib.TwoHot().encode(torch.arange(3.0))])
    assert all(torch.equal(a, b) for a, b in zip(*outs))


# -- RSSM and replay -------------------------------------------------------------------------------
def test_rssm_is_first_resets_state():
    torch.manual_seed(0)
    rssm = dl.RSSM(embed_dim=6, action_dim=2, deter=16, groups=4, classes=4, units=16)
    B, T = 3, 5
    embed, action = torch.randn(B, T, 6), torch.randn(B, T, 2)
    first = torch.zeros(B, T)
    first[:, 3] = 1
    states, post, prior = rssm.observe(embed, action, first)
    assert states["h"].shape == (B, T, 16) and states["z"].shape == (B, T, 16) and prior.shape == (B, T, 16)
    embed2 = embed.clone()
    embed2[:, :3] = torch.randn(B, 3, 6)  # a different history before the episode start
    states2, post2, _ = rssm.observe(embed2, action, first)
    assert torch.allclose(states["h"][:, 3], states2["h"][:, 3])  # h_3 forgets what came before
    assert torch.allclose(post[:, 3], post2[:, 3])
    assert not torch.allclose(states["h"][:, 2], states2["h"][:, 2])


# -- the fast update computes the straightforward one (same numbers up to float rounding) ---------------
def naive_observe(rssm: dl.RSSM, embed, action, is_first):
    """The posterior roll written plainly, one step at a time: mask, cat, Linear, GRU, cat, posterior MLP,
    sample (each drawing its own uniforms), then the prior on all h."""
    B, T = embed.shape[:2]
    state, hs, zs, post = rssm.initial(B), [], [], []
    keep = (1.0 - is_first).unsqueeze(-1)
    for t in range(T):
        h_prev, z_prev = state["h"] * keep[:, t], state["z"] * keep[:, t]
        h = rssm.gru(rssm.inp(torch.cat([z_prev, action[:, t] * keep[:, t]], -1)), h_prev)
        logits = rssm.post_net(torch.cat([h, embed[:, t]], -1))
        state = {"h": h, "z": rssm.sample(logits)}
        hs.append(h), zs.append(state["z"]), post.append(logits)
    h = torch.stack(hs, 1)
    return {"h": h, "z": torch.stack(zs, 1)}, torch.stack(post, 1), rssm.prior_net(h)


def grads(out: torch.Tensor, params: list) -> list:
    return torch.autograd.grad(out, params, allow_unused=True)


def test_observe_equals_the_plain_loop_in_values_and_gradients():
    """observe() takes the recurrence-free parts out of its loop (batched input halves, uniforms drawn in
    one call, masks only where an episode starts): values and gradients must be the plain loop's."""
    torch.manual_seed(0)
    rssm = dl.RSSM(embed_dim=6, action_dim=3, deter=16, groups=4, classes=4, units=16)
    B, T = 4, 7
    embed = torch.randn(B, T, 6, requires_grad=True)
    action = torch.eye(3)[torch.randint(3, (B, T))]
    first = torch.zeros(B, T)
    first[0, 0], first[2, 4] = 1, 1
    outs = []
    for fn in (rssm.observe, lambda *a: naive_observe(rssm, *a)):
        torch.manual_seed(5)
        states, post, prior = fn(embed, action, first)
        probe = (states["h"] * torch.linspace(-1, 1, 16)).sum() + (post.tanh() * prior).sum() + states["z"][..., 1].sum()
        outs.append([states["h"], states["z"], post, prior, *grads(probe, [embed, *rssm.parameters()])])
    for fast, plain in zip(*outs):
        assert torch.allclose(fast, plain, rtol=1e-5, atol=1e-6)
    assert torch.equal(outs[0][1].round(), outs[1][1].round())  # the same samples: the same draws, same order


def test_kl_losses_equal_two_separate_kls_with_their_stop_gradients():
    torch.manual_seed(0)
    post, prior = torch.randn(5, 12, requires_grad=True), torch.randn(5, 12, requires_grad=True)

    def kl(p_logits, q_logits):  # KL[p || q] over 3 groups of 4 classes, with 1% unimix
        p = dl.categorical_probs(p_logits.reshape(5, 3, 4), 0.01)
        q = dl.categorical_probs(q_logits.reshape(5, 3, 4), 0.01)
        return (p * (p.log() - q.log())).sum((-2, -1))

    l_dyn, l_rep = dl.kl_losses(post, prior, 3, 0.01, free_nats=0.0)
    n_dyn, n_rep = kl(post.detach(), prior), kl(post, prior.detach())
    assert torch.allclose(l_dyn, n_dyn) and torch.allclose(l_rep, n_rep)
    w = torch.arange(5.0)
    for fast, plain in zip(grads((w * (0.5 * l_dyn + 0.1 * l_rep)).sum(), [post, prior]),
                           grads((w * (0.5 * n_dyn + 0.1 * n_rep)).sum(), [post, prior])):
        assert torch.allclose(fast, plain, atol=1e-6)


def test_critic_loss_equals_the_sum_of_its_two_cross_entropies():
    torch.manual_seed(0)
    H, N, F_ = 4, 6, 5
    feat, reward, cont = torch.randn(H + 1, N, F_), torch.randn(H, N), (torch.rand(H, N) > 0.2).float()
    critic, slow = dl.Critic(F_, 8, 1), dl.Critic(F_, 8, 1)
    for net in (critic, slow):  # non-zero outputs, so the targets differ
        torch.nn.init.normal_(net.net[-1].weight)
    logp, ent = torch.randn(H, N), torch.rand(H, N)
    _, c_loss, _ = dl.actor_critic_losses(feat, logp, ent, reward, cont, critic, slow, dl.ReturnNorm(),
                                          0.9, 0.95, 3e-4, slow_reg=0.7)
    with torch.no_grad():
        value = critic.value(feat)
        ret = dl.lambda_returns(reward, cont, value, 0.9, 0.95)
        weight = torch.cat([torch.ones(1, N), torch.cumprod(0.9 * cont, 0)[:-1]])
        slow_target = slow.value(feat[:-1])
    logits = critic(feat[:-1])
    plain = (weight * (critic.twohot.loss(logits, ret) + 0.7 * critic.twohot.loss(logits, slow_target))).mean()
    assert torch.allclose(c_loss, plain, rtol=1e-5)
    for fast, ref in zip(grads(c_loss, list(critic.parameters())), grads(plain, list(critic.parameters()))):
        assert torch.allclose(fast, ref, rtol=1e-4, atol=1e-7)


def test_ids_embedding_equals_the_lookup():
    """The ids encoder writes nn.Embedding's lookup as index_select: the same values, the same gradient."""
    torch.manual_seed(0)
    space = gym.spaces.Box(2, 6, (3, 2, 2), np.int32)  # ids 2..6
    enc = dl.Encoder(gym.spaces.Dict({"cube": space}), units=8, layers=2, cnn_depth=4, id_embed=3)
    x = torch.randint(2, 7, (2, 5, 3, 2, 2))
    out = enc({"cube": x})
    lookup = enc.embeds["cube"](x.reshape(10, -1) - 2).flatten(1)  # (10, 12 cells * 3)
    plain = enc.nets["cube"](lookup).reshape(2, 5, -1)
    assert torch.equal(out, plain)
    w = torch.randn_like(out)
    params = list(enc.parameters())
    for fast, ref in zip(grads((w * out).sum(), params), grads((w * plain).sum(), params)):
        assert torch.allclose(fast, ref, atol=1e-6)


def test_terminal_start_states_get_zero_weight():
    """DreamerV3: an imagined trajectory's weight is c_0 prod γ c_k with c_0 = 1 - is_terminal of its start.
    The entropy term's gradient exposes the weights: d actor_loss / d H_t = -η w_t / (H N)."""
    H, N, gamma, eta = 3, 2, 0.9, 0.5
    feat, reward = torch.randn(H + 1, N, 4), torch.zeros(H, N)
    cont = torch.tensor([[1.0, 1.0], [0.0, 1.0], [1.0, 1.0]])  # trajectory 0 ends after its 2nd step
    ent = torch.ones(H, N, requires_grad=True)
    a_loss, _, _ = dl.actor_critic_losses(feat, torch.zeros(H, N), ent, reward, cont, dl.Critic(4, 8, 1),
                                          dl.Critic(4, 8, 1), dl.ReturnNorm(), gamma, 0.95, eta,
                                          start_cont=torch.tensor([1.0, 0.0]))  # start 1 is terminal
    w = -grads(a_loss, [ent])[0] * H * N / eta
    assert torch.allclose(w, torch.tensor([[1.0, 0.0], [gamma, 0.0], [0.0, 0.0]]))


def test_update_from_terminal_starts_only_leaves_actor_and_critic_unchanged():
    """End to end: if every replayed state is terminal, every imagined trajectory weighs zero, so the
    actor and the critic get zero gradients (and Adam's first step with a zero gradient moves nothing)."""
    env = dl.make_env("CartPole-v1")
    torch.manual_seed(0)
    agent = dl.Agent(env.observation_space, 2, tiny(imag_starts=8), torch.device("cpu"))
    before = [p.detach().clone() for m in (agent.actor, agent.critic) for p in m.parameters()]
    batch = cartpole_batch()
    batch["is_terminal"] = torch.ones_like(batch["is_terminal"])
    agent.update(batch)
    assert all(torch.equal(p, q) for p, q in zip(before, (p for m in (agent.actor, agent.critic)
                                                         for p in m.parameters())))


def test_replay_samples_contiguous_sequences_from_the_ring():
    replay = dl.Replay(capacity=8, num_envs=2, rng=np.random.default_rng(0))
    for i in range(11):  # rows 3..10 survive
        replay.add({"x": np.array([i, 100 + i])})
    seqs = replay.sample(64, 4)["x"]  # (64, 4)
    assert seqs.shape == (64, 4)
    assert (np.diff(seqs, axis=1) == 1).all()  # contiguous, never across the write pointer
    assert (seqs % 100).min() >= 3 and (seqs % 100).max() <= 10
    assert (seqs >= 100).any() and (seqs < 100).any()  # both env columns are drawn


# -- world model on CartPole -----------------------------------------------------------------------
def random_cartpole_batch(batch: int, length: int, seed: int = 0) -> dict:
    """Replay rows from a random policy on CartPole, as the training loop stores them."""
    env = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")])
    rng = np.random.default_rng(seed)
    replay = dl.Replay(10_000, 1, rng)
    obs, _ = env.reset(seed=seed)
    done = np.zeros(1, bool)
    row = dl.make_row(obs, np.zeros(1, int), np.zeros(1), np.ones(1, bool), done, 2)
    for _ in range(600):
        replay.add(row)
        a = rng.integers(0, 2, 1)
        obs, r, term, trunc, _ = env.step(a)
        row, done = dl.make_row(obs, a, r, done, term, 2), term | trunc
    return replay.sample(batch, length)


def test_world_model_loss_falls_on_fixed_cartpole_batch():
    torch.manual_seed(0)
    cfg = tiny(deter=32, units=32, groups=8, classes=8, wm_lr=1e-3)
    space = gym.make("CartPole-v1").observation_space
    agent = dl.Agent(space, 2, cfg, torch.device("cpu"))
    batch = dl.to_torch(random_cartpole_batch(8, 24), space, "cpu")
    assert batch["is_terminal"].sum() > 0  # the batch holds episode ends
    history = []
    for _ in range(200):
        loss, parts, _ = agent.wm.loss(batch, 1.0, (1.0, 0.5, 0.1))
        agent.opt_wm.zero_grad()
        loss.backward()
        agent.opt_wm.step()
        history.append(parts)
    first, last = history[0], history[-1]
    assert last["wm"] < 0.5 * first["wm"]
    assert last["dec"] < 0.5 * first["dec"] and last["rew"] < 0.5 * first["rew"] and last["con"] < first["con"]


# -- Dict observations (fake VoxelMine-like env) ---------------------------------------------------
class FakeDictEnv(gym.Env):
    """A tiny Dict-observation env shaped like VoxelMine: a 3x3x3 cube of block ids (-1 = unknown),
    a float vector, a Discrete facing, integer counts and a 16x16 RGB image. Reward 1 for action 2; ends
    after 12 steps."""

    def __init__(self):
        self.observation_space = gym.spaces.Dict({
            "voxels": gym.spaces.Box(-1, 5, (3, 3, 3), np.int8),
            "stats": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
            "facing": gym.spaces.Discrete(4),
            "inventory": gym.spaces.Box(0, 9999, (2,), np.int32),
            "rgb": gym.spaces.Box(0, 255, (16, 16, 3), np.uint8)})
        self.action_space = gym.spaces.Discrete(3)

    def _obs(self):
        vox = self.np_random.integers(-1, 6, (3, 3, 3)).astype(np.int8)
        rgb = np.full((16, 16, 3), 20 * self.t, np.uint8)
        return {"voxels": vox, "stats": np.array([self.t, 1.0, -2.0], np.float32), "facing": self.t % 4,
                "inventory": np.array([self.t * 100, 0], np.int32), "rgb": rgb}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), float(action == 2), self.t >= 12, False, {}


@pytest.fixture
def fake_dict_env():
    gym.register("FakeDict-v0", entry_point=FakeDictEnv)
    yield "FakeDict-v0"
    gym.registry.pop("FakeDict-v0", None)


def test_dict_observations_encode_decode(fake_dict_env):
    env = gym.make(fake_dict_env)
    space = env.observation_space
    assert {k: dl.obs_kind(s) for k, s in space.spaces.items()} == \
        {"voxels": "ids", "stats": "vector", "facing": "ids", "inventory": "vector", "rgb": "image"}
    cfg = tiny()
    wm = dl.WorldModel.for_space(space, 3, cfg)
    rows = [dl.make_row({k: np.asarray(v)[None] for k, v in env.reset(seed=i)[0].items()},
                        np.zeros(1, int), np.zeros(1), np.ones(1, bool), np.zeros(1, bool), 3) for i in range(6)]
    batch = dl.to_torch({k: np.stack([r[k] for r in rows], 1).repeat(2, 0) for k in rows[0]}, space, "cpu")  # (2, 6)
    assert batch["obs"]["voxels"].dtype == torch.long and batch["obs"]["rgb"].shape == (2, 6, 16, 16, 3)
    loss, parts, states = wm.loss(batch, 1.0, (1.0, 0.5, 0.1))
    assert torch.isfinite(loss) and parts["dec"] > 0
    loss.backward()
    for name in ("voxels", "stats", "facing", "inventory", "rgb"):  # every branch gets a gradient
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in wm.encoder.nets[name].parameters())
    pred = wm.decoder.predict(wm.rssm.feat(states))
    assert pred["voxels"].shape == (2, 6, 3, 3, 3) and pred["voxels"].min() >= -1 and pred["voxels"].max() <= 5
    assert pred["rgb"].shape == (2, 6, 16, 16, 3) and pred["stats"].shape == (2, 6, 3)



def test_decoder_scales_weigh_only_their_key(fake_dict_env):
    space = gym.make(fake_dict_env).observation_space
    torch.manual_seed(0)
    dec = dl.Decoder(space, 12, 16, 2, 4)
    feat = torch.randn(2, 3, 12)
    obs = {k: torch.as_tensor(np.stack([[s.sample() for _ in range(3)] for _ in range(2)])) for k, s in space.spaces.items()}
    obs = {k: v.long() if dl.obs_kind(space[k]) == "ids" else v.float() for k, v in obs.items()}
    base = dec.loss(feat, obs)  # (2, 3)
    only = dl.Decoder(gym.spaces.Dict({"stats": space["stats"]}), 12, 16, 2, 4)
    only.nets["stats"].load_state_dict(dec.nets["stats"].state_dict())
    dec.scales["stats"] = 5.0
    torch.testing.assert_close(dec.loss(feat, obs), base + 4.0 * only.loss(feat, {"stats": obs["stats"]}))

def test_dict_env_end_to_end(fake_dict_env, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = dl.train(tiny(env=fake_dict_env, steps=150, name="dict"))
    assert out["updates"] > 0 and out["episodes"] >= 10
    for f in ("config.json", "metrics.csv", "checkpoint.pt", "returns.png", "open_loop.png"):
        assert os.path.exists(os.path.join(out["run_dir"], f)), f


# -- runs: outputs, resume, determinism, errors ----------------------------------------------------
def test_end_to_end_outputs_and_resume(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = dl.train(tiny(steps=200, name="e2e"))
    run_dir = out["run_dir"]
    for f in ("config.json", "metrics.csv", "checkpoint.pt", "returns.png", "open_loop.png"):
        assert os.path.exists(os.path.join(run_dir, f)), f
    rows = read_metrics(run_dir)
    assert [int(r["env_step"]) for r in rows] == [50, 100, 150, 200]
    assert float(rows[-1]["wm"]) > 0 and int(rows[-1]["updates"]) == out["updates"] > 0
    ck = torch.load(os.path.join(run_dir, "checkpoint.pt"), weights_only=False)
    assert ck["step"] == 200 and ck["replay"]["size"] == 200

    out2 = dl.train(tiny(steps=300, name="e2e", resume=True))
    rows = read_metrics(run_dir)
    assert [int(r["env_step"]) for r in rows] == [50, 100, 150, 200, 250, 300]  # continued, no duplicates
    assert out2["updates"] == out["updates"] + 50  # train ratio 16 / (4 * 8) = 1 update per 2 env steps
    ck = torch.load(os.path.join(run_dir, "checkpoint.pt"), weights_only=False)
    assert ck["step"] == 300 and ck["replay"]["size"] == 300 and len(ck["recent"]) == min(20, ck["episodes"]) > 0
    assert float(rows[-1]["return_avg20"]) == pytest.approx(np.mean(ck["recent"]), rel=1e-4)


def test_same_seed_same_metrics(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runs = [dl.train(tiny(steps=150, seed=s, name=n, plots=False)) for s, n in ((3, "a"), (3, "b"), (4, "c"))]
    a, b, c = (read_metrics(r["run_dir"]) for r in runs)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in dl.TIMING_FIELDS} for r in rows]
    assert strip(a) == strip(b)
    assert strip(a) != strip(c)  # and the seed matters


def test_updates_bitwise_equal_on_one_and_two_threads():
    """The CartPole-size update gives the same bits on 1 and 2 torch threads (forward on both threads,
    backward on one: LayerNorm's parameter gradients would otherwise be summed per thread)."""
    env = dl.make_env("CartPole-v1")
    cfg = dl.Config()  # full size: tiny tensors never reach torch's parallel code paths
    torch.manual_seed(0)
    agent = dl.Agent(env.observation_space, 2, cfg, torch.device("cpu"))
    B, T = cfg.batch_size, cfg.seq_len
    batch = {"obs": {"obs": torch.randn(B, T, 4)}, "action": torch.eye(2)[torch.randint(2, (B, T))],
             "reward": torch.ones(B, T), "is_first": (torch.rand(B, T) < 0.05).float(),
             "is_terminal": (torch.rand(B, T) < 0.05).float()}
    params = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        torch.manual_seed(1)
        a = copy.deepcopy(agent)
        try:
            for _ in range(2):
                a.update(batch)
        finally:
            torch.set_num_threads(1)
        params.append([p.detach().clone() for m in (a.wm, a.actor, a.critic) for p in m.parameters()])
    assert all(torch.equal(p, q) for p, q in zip(*params))


def cartpole_batch(B=4, T=8):
    """A fixed random replay batch shaped like CartPole's (B, T)."""
    torch.manual_seed(2)
    return {"obs": {"obs": torch.randn(B, T, 4)}, "action": torch.eye(2)[torch.randint(2, (B, T))],
            "reward": torch.ones(B, T), "is_first": (torch.rand(B, T) < 0.1).float(),
            "is_terminal": (torch.rand(B, T) < 0.1).float()}


@pytest.mark.slow  # torch.compile from a cold cache takes 2-3 minutes on 2 cores: run it with -m slow
@pytest.mark.skipif(not any(shutil.which(c) for c in ("g++", "clang++", "c++")), reason="needs a C++ compiler")
def test_compiled_update_matches_eager():
    """--compile computes the eager update: same random draws (fallback_random), so after two updates the
    losses and every parameter agree up to float rounding (a mis-wired compiled loss would not), and it
    really compiled (a fall-back to eager would warn, and agree trivially)."""
    env, batch = dl.make_env("CartPole-v1"), cartpole_batch()
    stats, params = [], []
    for compiled in (False, True):
        torch.manual_seed(0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            agent = dl.Agent(env.observation_space, 2, tiny(compile=compiled, imag_starts=16), torch.device("cpu"))
            init = [p.detach().clone() for m in (agent.wm, agent.actor, agent.critic) for p in m.parameters()]
            torch.manual_seed(1)
            stats.append([agent.update(batch) for _ in range(2)])
        assert not [str(w.message) for w in caught if "--compile" in str(w.message)]
        params.append([p.detach().clone() for m in (agent.wm, agent.actor, agent.critic) for p in m.parameters()])
    for eager, comp in zip(*stats):
        assert eager.keys() == comp.keys()
        assert all(abs(eager[k] - comp[k]) <= 1e-4 * (1 + abs(eager[k])) for k in eager), (eager, comp)
    assert all(torch.allclose(p, q, rtol=1e-4, atol=1e-6) for p, q in zip(*params))
    assert max((p - q).abs().max() for p, q in zip(params[0], init)) > 1e-4  # and the updates moved them

def fallback_run(monkeypatch, how):
    """Two updates with --compile broken in one way (`how`), and the eager reference; -> (warnings, runs)."""
    env, batch = dl.make_env("CartPole-v1"), cartpole_batch()
    runs, caught = [], []
    for compiled in (False, True):
        with monkeypatch.context() as m:
            if compiled and how == "no compiler":
                m.setattr(dl.shutil, "which", lambda name: None)
            if compiled and how == "option":
                m.setattr(dl, "COMPILE_OPTIONS", {**dl.COMPILE_OPTIONS, "no_such_inductor_option": True})
            if compiled and how == "compile fails":
                def broken(fn, **kw):
                    def call(*a, **k):
                        raise RuntimeError("inductor: C++ compile failed\nlong log")
                    return call
                m.setattr(dl.torch, "compile", broken)
            with warnings.catch_warnings(record=True) as w:
                warnings.simplefilter("always")
                torch.manual_seed(0)
                agent = dl.Agent(env.observation_space, 2, tiny(compile=compiled, imag_starts=16), torch.device("cpu"))
                torch.manual_seed(1)
                stats = [agent.update(batch) for _ in range(2)]
            caught += [str(x.message) for x in w if "--compile" in str(x.message)]
        runs.append((stats, [p.detach().clone() for p in agent.wm.parameters()]))
    return caught, runs


@pytest.mark.parametrize("how,says", [("no compiler", "no C++ compiler"), ("option", "no_such_inductor_option"),
                                      ("compile fails", "compiling failed (RuntimeError: inductor: C++ compile failed)")])
def test_compile_falls_back_to_eager_with_one_warning(monkeypatch, how, says):
    caught, (eager, fallen) = fallback_run(monkeypatch, how)
    assert len(caught) == 1 and says in caught[0] and "eager" in caught[0]
    assert eager[0] == fallen[0] and all(torch.equal(p, q) for p, q in zip(eager[1], fallen[1]))  # same numbers


@pytest.mark.parametrize("phase", ["update_world_model", "imagined_losses"])
def test_eager_update_error_raises_not_falls_back(monkeypatch, phase):
    """Only a compiled phase falls back to eager: an exception in an eager update propagates, with no
    "--compile" warning and no second try."""
    calls = []

    def broken(self, *a, **k):
        calls.append(1)
        raise RuntimeError("a bug in the update")
    monkeypatch.setattr(dl.Agent, phase, broken)
    agent = dl.Agent(dl.make_env("CartPole-v1").observation_space, 2, tiny(), torch.device("cpu"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning would fail the test
        with pytest.raises(RuntimeError, match="a bug in the update"):
            agent.update(cartpole_batch())
    assert calls == [1]


def test_greedy_evaluation_logged_and_leaves_training_unchanged(tmp_path, monkeypatch):
    """eval_return appears on evaluation rows only, is reproducible, and evaluating (on a fork of the
    RNG, on env seeds of its own) does not change any training column."""
    monkeypatch.chdir(tmp_path)
    runs = [dl.train(tiny(steps=150, seed=3, name=n, plots=False, eval_every=e, eval_episodes=2))
            for n, e in (("e", 100), ("e2", 100), ("none", 0))]
    a, b, c = (read_metrics(r["run_dir"]) for r in runs)
    assert [r["eval_return"] != "" for r in a] == [False, True, False]  # rows at 50, 100, 150
    assert float(a[1]["eval_return"]) >= 8 and a[1]["eval_return"] == b[1]["eval_return"]
    env = dl.make_env("CartPole-v1")
    agent = dl.Agent(env.observation_space, 2, tiny(), torch.device("cpu"))
    rows, ret = dl.collect_episode(agent, tiny(), seed=7, max_len=500)
    assert ret == len(rows["is_first"]) and rows["is_first"][0] == 1  # +1 per step, the last step's included
    strip = lambda rows: [{k: v for k, v in r.items() if k not in (*dl.TIMING_FIELDS, "eval_return")} for r in rows]
    assert strip(a) == strip(c)


def test_imagination_from_a_subset_of_starts():
    env = dl.make_env("CartPole-v1")
    cfg = tiny(imag_starts=5)
    agent = dl.Agent(env.observation_space, 2, cfg, torch.device("cpu"))
    seen = []
    agent.update_actor_critic = lambda start, start_cont: seen.append(start["h"].shape) or {}
    rows = [dl.make_row(np.zeros((1, 4), np.float32), np.zeros(1, int), np.ones(1), np.array([t == 0]),
                        np.zeros(1, bool), 2) for t in range(cfg.seq_len)]
    replay = dl.Replay(64, 1, np.random.default_rng(0))
    for r in rows:
        replay.add(r)
    agent.update(dl.to_torch(replay.sample(cfg.batch_size, cfg.seq_len), env.observation_space, "cpu"))
    assert seen == [torch.Size([5, cfg.deter])]  # 5 of the B * T = 32 posterior states


def test_imagined_continue_flags_mode_or_probability():
    env = dl.make_env("CartPole-v1")
    agent = dl.Agent(env.observation_space, 2, tiny(), torch.device("cpu"))
    torch.nn.init.constant_(agent.wm.cont[-1].bias, -0.5)  # p(continue) = sigmoid(-0.5 + ...) around 0.4
    start = agent.wm.rssm.initial(6)
    torch.manual_seed(0)
    _, _, _, mode = agent.wm.imagine(start, agent.actor.sample, 4)
    torch.manual_seed(0)
    _, _, _, prob = agent.wm.imagine(start, agent.actor.sample, 4, cont_mode=False)
    assert mode.shape == prob.shape == (4, 6)
    assert set(mode.unique().tolist()) <= {0.0, 1.0} and ((prob > 0) & (prob < 1)).all()
    assert torch.equal(mode, (prob > 0.5).float())  # the mode is the thresholded probability
    with pytest.raises(ValueError, match="imag_cont"):
        dl.validate(tiny(imag_cont="mean"))


def test_target_return_stops_the_run_early(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # a random CartPole policy averages ~22, so 8 is reached as soon as 20 episodes have ended
    out = dl.train(tiny(steps=5_000, target_return=8.0, train_ratio=4, name="target", plots=False))
    assert out["env_steps"] < 1_000 and out["return_avg20"] >= 8.0
    assert int(read_metrics(out["run_dir"])[-1]["env_step"]) == out["env_steps"]  # the last row is logged


def test_target_return_logs_the_stopping_step_once(tmp_path, monkeypatch):
    """With a row at every step, the step that meets the target is a log step: it must not get a second,
    empty row (a repeated env_step in metrics.csv)."""
    monkeypatch.chdir(tmp_path)
    out = dl.train(tiny(steps=5_000, target_return=8.0, train_ratio=4, log_every=1, name="once", plots=False))
    steps = [int(r["env_step"]) for r in read_metrics(out["run_dir"])]
    assert steps[-1] == out["env_steps"] and len(steps) == len(set(steps))


def test_voxelmine_table1_from_the_policy_protocol(tmp_path, monkeypatch, eval_outcomes):
    """ladder_table drives the agent through envs.evaluate (reset/act on single observations) and
    writes RWM Table 1: per task SR, SL, SVR over the episodes, reproducibly."""
    monkeypatch.chdir(tmp_path)
    cfg = tiny(env="VoxelMine-v0", task="diamond", steps=100, ladder_episodes=1, ladder_seed=1_000_005, name="vm",
               plots=False, out=os.path.join("results", "dreamer_lite"))
    out = dl.train(cfg)
    assert out["run_dir"] == os.path.join("results", "dreamer_lite", "vm")
    md = rwm.main(["table", "--runs", "results", "--eval-seed", "1000005", "--episodes", "1"])
    assert "| dreamer_lite | 100 |" in md  # where rwm.py table looks for it
    table = out["table1"]
    assert set(table) == {"stone", "iron", "gold", "diamond"}
    assert all(t["episodes"] == 1 for t in table.values())
    played = eval_outcomes()  # what the evaluation episode's env recorded
    assert {t: {k: table[t][k] for k in ("SR", "SVR")} for t in played} == played
    saved = dl.json.load(open(os.path.join(out["run_dir"], "eval.json")))
    assert saved["seeds"] == [1_000_005, 1_000_005] and saved["table1"]["stone"]["SR"] == table["stone"]["SR"]
    assert dl.json.load(open(os.path.join(out["run_dir"], "eval_s100.json"))) == saved  # kept per training budget
    with pytest.raises(ValueError, match="needs a VoxelMine env"):
        dl.validate(tiny(ladder_episodes=3))


def test_continuous_actions_rejected(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="Discrete actions only"):
        dl.train(tiny(env="Pendulum-v1", steps=100))
    with pytest.raises(SystemExit, match="Discrete actions only"):
        dl.main(["--env", "Pendulum-v1", "--quiet"])


def test_bad_config_rejected():
    with pytest.raises(ValueError, match="prefill"):
        dl.validate(tiny(prefill=4, seq_len=8))
    with pytest.raises(ValueError, match="imag_starts"):
        dl.validate(tiny(imag_starts=-1))
    with pytest.raises(ValueError, match="profile"):
        dl.validate(tiny(profile=-2))
    with pytest.raises(ValueError, match="device"):
        dl.pick_device("tpu")


def test_nan_loss_stops_with_step_and_keeps_checkpoint(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    loss = dl.WorldModel.loss
    monkeypatch.setattr(dl.WorldModel, "loss", lambda self, *a: (loss(self, *a)[0] * float("nan"), *loss(self, *a)[1:]))
    with pytest.raises(FloatingPointError, match=r"env step 20[0-9], update 0: world model loss is nan"):
        dl.train(tiny(steps=400, prefill=200, ckpt_every=100, name="nan"))
    ck = torch.load(os.path.join("runs", "dreamer_lite", "nan", "checkpoint.pt"), weights_only=False)
    assert ck["step"] == 200 and all(torch.isfinite(v).all() for v in ck["wm"].values())


def test_cli_parses_every_config_field():
    cfg = dl.parse_config(["--steps", "7", "--no-plots", "--train-ratio", "2.5", "--env", "X"])
    assert (cfg.steps, cfg.plots, cfg.train_ratio, cfg.env) == (7, False, 2.5, "X")
    helps = dl._field_help()
    assert set(helps) == {f.name for f in dataclasses.fields(dl.Config)}  # every flag explained
    with pytest.raises(SystemExit):  # one spelling across the scripts: dashes
        dl.parse_config(["--train_ratio", "2.5"])


def test_per_env_defaults_fill_only_the_flags_not_given_and_help_prints_them(capsys):
    for env, (kv, why) in dl.ENV_DEFAULTS.items():
        cfg = dl.parse_config(["--env", env])
        assert all(getattr(cfg, k) == v for k, v in kv.items()), env
        key = next(iter(kv))
        other = {float: 3.5, int: 3, str: "mode"}[type(kv[key])]
        assert getattr(dl.parse_config(["--env", env, f"--{dl.flag(key)}", str(other)]), key) == other  # the flag wins
    cfg = dl.parse_config(["--env", "Acrobot-v1"])  # no entry: the dataclass defaults
    assert cfg.train_ratio == dl.Config.train_ratio and cfg.imag_cont == dl.Config.imag_cont
    with pytest.raises(SystemExit):
        dl.parse_config(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    for env, (kv, why) in dl.ENV_DEFAULTS.items():
        assert " ".join(f"--{dl.flag(k)} {v}" for k, v in kv.items()) in help_text
        assert " ".join(why.split()) in help_text
        for k, v in kv.items():
            assert f"{env}: {v}" in help_text  # in the flag's own help line too


def test_profile_times_every_phase_of_a_real_update():
    cfg = tiny(profile=2, prefill=64)
    ms = dl.profile_update(cfg, warmup=1)
    assert list(ms)[-2:] == ["other", "total"]
    assert all(v > 0 for k, v in ms.items() if k != "other")
    assert abs(sum(v for k, v in ms.items() if k != "total") - ms["total"]) < 1e-6
    assert dl.backward_one_thread.__name__ == "backward_one_thread"  # the timing wrapper is removed again
    table = dl.profile_table(cfg, ms)
    assert "| observe loop |" in table and "| imagination |" in table and "| total |" in table


# -- slow learning check (python -m pytest tests/test_dreamer.py -m slow) --------------------------
@pytest.mark.slow
def test_slow_cartpole_learns_within_10k_steps(tmp_path, monkeypatch):
    """The default agent beats a random policy (mean return ~22) by far within 10k env steps
    (seed 0 logged a window mean of 380 at 5k steps; ~8 minutes on a shared 2-core CPU)."""
    monkeypatch.chdir(tmp_path)
    dl.train(dl.Config(env="CartPole-v1", steps=10_000, seed=0, threads=1, quiet=True, plots=False, name="s0"))
    rows = read_metrics(os.path.join("runs", "dreamer_lite", "s0"))
    assert max(float(r["episode_return"]) for r in rows if r["episode_return"] not in ("", "nan")) >= 100


# -- benchmarks (python -m pytest tests/test_dreamer.py -m bench -s) --------------------------------
@pytest.mark.bench
def test_bench_throughput(tmp_path, monkeypatch):
    """Env steps/s and updates/s at the default config (train ratio, model size), 2 threads, CartPole."""
    monkeypatch.chdir(tmp_path)
    cfg = dl.Config(steps=3_000, prefill=1_000, log_every=1_000, threads=2, quiet=True, plots=False, name="bench")
    dl.train(cfg)
    rows = read_metrics(os.path.join("runs", "dreamer_lite", "bench"))[1:]  # after prefill
    sps = np.mean([float(r["sps"]) for r in rows])
    ups = np.mean([float(r["ups"]) for r in rows])
    print(f"\ndreamer_lite CartPole-v1, 2 threads, train_ratio {cfg.train_ratio}, B {cfg.batch_size} x T {cfg.seq_len}:"
          f" {sps:.1f} env steps/s, {ups:.2f} updates/s ({1000 / ups:.0f} ms per update incl. acting)")
    assert abs(ups / sps - cfg.train_ratio / (cfg.batch_size * cfg.seq_len)) < 0.05  # the train ratio is kept


@pytest.mark.bench
def test_bench_update_cost_all_starts_against_128():
    """ms per update (world model + actor-critic) at the CartPole defaults with imagination from all
    B * T = 512 posterior states (DreamerV3) and from 128 of them (our default), back to back."""
    env = dl.make_env("CartPole-v1")
    replay, rng = dl.Replay(1_000, 1, np.random.default_rng(0)), np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    for t in range(600):
        a = int(rng.integers(2))
        obs, r, term, trunc, _ = env.step(a)
        replay.add(dl.make_row(obs[None], np.array([a]), np.array([r]), np.array([t == 0]), np.array([term]), 2))
        if term or trunc:
            obs, _ = env.reset()
    ms = {}
    for starts in (0, 128):
        agent = dl.Agent(env.observation_space, 2, dl.Config(imag_starts=starts), torch.device("cpu"))
        batch = lambda: dl.to_torch(replay.sample(16, 32), env.observation_space, "cpu")
        for _ in range(3):
            agent.update(batch())
        t0 = time.perf_counter()
        for _ in range(15):
            agent.update(batch())
        ms[starts] = (time.perf_counter() - t0) / 15 * 1000
    print(f"\nms per update, one thread: all 512 starts {ms[0]:.0f}, 128 starts {ms[128]:.0f}")
    assert ms[128] < ms[0]


def interleaved_update_ms(agents, round_batches, updates=30, warmup=3):
    """Median ms per update of each agent ({name: Agent}), the agents taking turns update by update so that
    a drift in the machine's speed hits all alike. round_batches() -> {name: replay batch} for one round."""
    ms = {name: [] for name in agents}
    for i in range(warmup + updates):
        batches = round_batches()
        for name, agent in agents.items():
            t0 = time.perf_counter()
            agent.update(batches[name])
            if i >= warmup:
                ms[name].append(1000 * (time.perf_counter() - t0))
    return {name: float(np.median(v)) for name, v in ms.items()}


@pytest.mark.bench
@pytest.mark.skipif(not os.environ.get("DREAMER_BEFORE"), reason="set DREAMER_BEFORE=<an older dreamer_lite.py>")
@pytest.mark.parametrize("env_id", ["CartPole-v1", "VoxelMine-v0"])
def test_bench_update_cost_against_an_older_version(env_id):
    """ms per update at the env's defaults (ENV_DEFAULTS), this dreamer_lite.py against an older copy
    (DREAMER_BEFORE), interleaved update by update on the same replayed batches, 2 threads; medians."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("dreamer_lite_before", os.environ["DREAMER_BEFORE"])
    before = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(before)
    torch.set_num_threads(2)
    cfg = dl.parse_config(["--env", env_id, "--task", "diamond"])
    env = dl.make_vector_env(cfg)
    replay = dl.random_replay(env, cfg, 600, np.random.default_rng(0))
    agents = {}
    for name, mod in (("before", before), ("now", dl)):
        torch.manual_seed(0)
        agents[name] = mod.Agent(env.single_observation_space, env.single_action_space.n,
                                 mod.Config(**{k: v for k, v in dataclasses.asdict(cfg).items()
                                               if k in {f.name for f in dataclasses.fields(mod.Config)}}),
                                 torch.device("cpu"))
    sample = lambda: dl.to_torch(replay.sample(cfg.batch_size, cfg.seq_len), env.single_observation_space, "cpu")
    med = interleaved_update_ms(agents, lambda: dict.fromkeys(agents, sample()))  # both on the same batch
    print(f"\n{env_id} defaults, 2 threads, ms per update: before {med['before']:.1f}, now {med['now']:.1f}, "
          f"{med['before'] / med['now']:.2f}x")
    torch.set_num_threads(1)
    assert med["now"] < med["before"]


@pytest.mark.bench
@pytest.mark.parametrize("env_id", ["CartPole-v1", "VoxelMine-v0"])
def test_bench_update_overhead_floor(env_id):
    """How much of an update at the env's defaults is per-op overhead: the same update with one sequence
    and one imagination start (the same ops and loops, ~1/16 of the world model's arithmetic and 1/128 of
    the imagination's) against the defaults, interleaved update by update, 2 threads; medians."""
    torch.set_num_threads(2)
    cfg = dl.parse_config(["--env", env_id, "--task", "diamond"])
    env = dl.make_vector_env(cfg)
    replay = dl.random_replay(env, cfg, 600, np.random.default_rng(0))
    sizes = {"defaults": (cfg.batch_size, cfg.imag_starts), "floor": (1, 1)}
    agents = {name: dl.Agent(env.single_observation_space, env.single_action_space.n,
                             dataclasses.replace(cfg, imag_starts=starts), torch.device("cpu"))
              for name, (_, starts) in sizes.items()}
    sample = lambda b: dl.to_torch(replay.sample(b, cfg.seq_len), env.single_observation_space, "cpu")
    med = interleaved_update_ms(agents, lambda: {name: sample(b) for name, (b, _) in sizes.items()})
    print(f"\n{env_id} defaults, 2 threads, ms per update: {med['defaults']:.1f}; with B = 1 and one imagination "
          f"start {med['floor']:.1f} ({100 * med['floor'] / med['defaults']:.0f}%)")
    torch.set_num_threads(1)
    assert med["floor"] < med["defaults"]


@pytest.mark.bench
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bench_cartpole_return_450_within_50k_steps(seed, tmp_path, monkeypatch):
    """CartPole target at its defaults (ENV_DEFAULTS): mean return of 20 consecutive training episodes >= 450
    within 50,000 env steps, in at most 30 minutes on 2 cores (each seed alone, two threads)."""
    monkeypatch.chdir(tmp_path)
    cfg = dl.parse_config(["--env", "CartPole-v1", "--steps", "50000", "--seed", str(seed), "--threads", "2",
                           "--target_return", "450", "--quiet", "--no-plots", "--name", f"s{seed}"])
    dl.train(cfg)
    rows = read_metrics(os.path.join("runs", "dreamer_lite", f"s{seed}"))
    best = max(float(r["return_avg20"]) for r in rows if r["return_avg20"] not in ("", "nan"))
    wall = float(rows[-1]["wall"])
    print(f"\nseed {seed}: best mean return over 20 episodes {best:.1f} at {rows[-1]['env_step']} steps, "
          f"wall {wall / 60:.1f} min")
    assert best >= 450 and wall <= 1800

"""γ-Progress AWML: EMA (Eq. 5), the world-model loss (Section 5), the reward sign (Eq. 6), learning
on validation cases, the end-to-end run (outputs, resume, determinism) and bad input."""
import csv
import dataclasses
import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import torch

import envs
import gamma_progress as gp

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def tiny_model(env, hidden=32, seed=0):
    torch.manual_seed(seed)
    return gp.ComponentWorldModel(env.groups, envs.N_SLOTS, envs.OBS_DIM, 4, 2, hidden, pos_scale=envs.ROOM_HALF,
                                  n_actions=len(envs.GAZE_STEPS_DEG))


def test_ema_update_is_eq5():
    env = envs.PlayroomEnv()
    wm = tiny_model(env)
    sig = gp.GammaProgress(wm, gamma=0.9, mixture=False)
    with torch.no_grad():
        for p in wm.parameters():
            p.add_(torch.randn_like(p))  # θ_new moves away from θ_old
    old = [p.clone() for p in sig.theta_old.parameters()]
    sig.update(None, None)
    for p_old, p_before, p_new in zip(sig.theta_old.parameters(), old, wm.parameters()):
        assert torch.allclose(p_old, 0.9 * p_before + 0.1 * p_new, atol=1e-6)


def test_mixture_is_eq4_normalised_and_forgets_the_init():
    env = envs.PlayroomEnv()
    wm = tiny_model(env)
    theta_0 = [p.clone() for p in wm.parameters()]
    sig, g = gp.GammaProgress(wm, gamma=0.9, mixture=True), 0.9
    thetas = []
    for k in range(3):
        with torch.no_grad():
            for p in wm.parameters():
                p.add_(torch.randn_like(p))
        thetas.append([p.clone() for p in wm.parameters()])
        sig.update(None, None)
        if k == 0:  # after the first update θ_old = θ_1: nothing of θ_0 is left
            for p_old, p_1 in zip(sig.theta_old.parameters(), thetas[0]):
                assert torch.allclose(p_old, p_1, atol=1e-6)
    w = torch.tensor([g ** 2, g, 1.0]) / (1 + g + g ** 2)  # Eq. 4: γ^(k-i) over θ_1..θ_3, summing to 1
    for j, p_old in enumerate(sig.theta_old.parameters()):
        want = sum(w[i] * thetas[i][j] for i in range(3))
        assert torch.allclose(p_old, want, atol=1e-5)
        assert not torch.allclose(p_old, theta_0[j] * g ** 3 + (1 - g ** 3) * want, atol=1e-3)  # the ema mode
    assert sig.decay() == pytest.approx(1 - 0.1 / (1 - 0.9 ** 3))


def test_paired_loss_equals_two_separate_passes():
    env = envs.PlayroomEnv()
    wm_a, wm_b = tiny_model(env, seed=0), tiny_model(env, seed=1)
    x, a = torch.rand(5, 6, envs.OBS_DIM), torch.randint(0, 9, (5, 5))
    x[:, :, 2 * envs.N_SLOTS:3 * envs.N_SLOTS] = (x[:, :, 2 * envs.N_SLOTS:3 * envs.N_SLOTS] > 0.5).float()  # 0/1 masks
    with torch.no_grad():
        la, lb = gp.paired_loss(wm_a, wm_b, x, a, ce_weight=0.5)
        assert la.shape == lb.shape == (len(env.groups), 5)
        assert torch.allclose(la, wm_a.loss(x, a, 0.5), atol=1e-5)
        assert torch.allclose(lb, wm_b.loss(x, a, 0.5), atol=1e-5)
        assert not torch.allclose(la, lb)


def test_group_progress_is_an_ema_of_each_groups_progress_where_it_is_shown():
    env = envs.PlayroomEnv()
    sig = gp.GammaProgress(tiny_model(env), gamma=0.9, group_rate=0.5)
    K, B = 4, 3
    progress = torch.tensor([[1.0, 3.0, 5.0], [2.0, 2.0, 2.0], [9.0, 9.0, 9.0], [0.0, 0.0, 4.0]])  # (K, B)
    masks = torch.zeros(K, B, 2, 2)  # (K, B, τ_out, S): which output frames show group k
    masks[0, 0, :, 0] = 1  # window 0: group 0 in both frames
    masks[0, 1, 0, 1] = 1  # window 1: group 0 in frame 0, group 1 in frame 1
    masks[1, 1, 1, 0] = 1
    masks[3, 2, :, :] = 1  # window 2: group 3 in both frames; group 2 is never shown

    class Stub:
        def targets(self, x):
            return None, masks

    sig.progress, sig.theta_new = lambda x, a: progress, Stub()
    r = sig.reward(None, None)
    # ρ_0: 2 windows, mean 2 -> 0 + (1 - 0.5²)·2 = 1.5; ρ_1: 1 window -> 0.5·2 = 1; ρ_2 stays 0; ρ_3: 0.5·4 = 2
    assert torch.allclose(sig.rho, torch.tensor([1.5, 1.0, 0.0, 2.0]))
    assert torch.allclose(r, torch.tensor([1.5, 0.5 * 1.5 + 0.5 * 1.0, 2.0]))
    # replayed later, the same windows are credited with the ρ of that time (--q-reward current)
    sig.rho = torch.tensor([0.0, 4.0, 1.0, 1.0])
    assert torch.allclose(sig.score(None, None), torch.tensor([0.0, 0.5 * 0.0 + 0.5 * 4.0, 1.0]))


def test_reward_scale_divide_uses_the_running_scale_without_updating_it():
    scale = gp.RewardScale(0.5)
    assert np.allclose(scale.divide(np.array([3.0])), [3.0])  # nothing seen yet: unchanged
    scale.normalize(np.array([2.0, 4.0]))  # sq: 0 -> 0.5 · 4 = 2 -> 2 + 0.5 (16 - 2) = 9; / (1 - 0.5²) = 12
    assert scale.sq == pytest.approx(9.0)
    assert np.allclose(scale.divide(np.array([1.0])), [1 / np.sqrt(12.0)], atol=1e-6)
    assert scale.sq == pytest.approx(9.0) and scale.n == 2


def test_loss_formula_and_masking():
    K, B, T, S = 2, 3, 2, 2
    g = torch.Generator().manual_seed(0)
    pos, c = torch.randn(K, B, T, S, 2, generator=g), torch.randn(K, B, T, S, 2, generator=g)
    logit = torch.randn(K, B, T, S, generator=g)
    m = (torch.rand(K, B, T, S, generator=g) > 0.5).float()
    valid = torch.tensor([[1.0, 1.0], [1.0, 0.0]])  # component 1 has one real agent
    loss = gp.world_model_loss(pos, logit, c, m, valid)
    expected = torch.zeros(K, B)
    for k in range(K):
        for b in range(B):
            for t in range(T):
                for i in range(S):
                    if valid[k, i]:
                        p = torch.sigmoid(logit[k, b, t, i])
                        ce = -(m[k, b, t, i] * torch.log(p) + (1 - m[k, b, t, i]) * torch.log(1 - p))
                        expected[k, b] += m[k, b, t, i] * ((pos[k, b, t, i] - c[k, b, t, i]) ** 2).sum() + ce
    assert torch.allclose(loss, expected, atol=1e-5)
    # a masked-out position contributes nothing, however wrong it is
    pos2 = pos.clone()
    pos2[m == 0] += 100.0
    assert torch.allclose(gp.world_model_loss(pos2, logit, c, m, valid), loss)
    pos3 = pos.clone()
    pos3[1, :, :, 1] += 100.0  # the padded slot of component 1
    assert torch.allclose(gp.world_model_loss(pos3, logit, c, m, valid), loss)


def test_components_are_independent():
    """Changing the observation of one group's slots changes only that component's output."""
    env = envs.PlayroomEnv("mixture", "chasing")
    wm = tiny_model(env)
    x = torch.rand(4, 6, envs.OBS_DIM)
    a = torch.randint(0, 9, (4, 5))
    pos, logit = wm(x, a)
    x2 = x.clone()
    x2[:, :4, 2 * 6:2 * 8] += 1.0  # positions of slots 6 and 7 (quadrant 3) in the input window
    pos2, logit2 = wm(x2, a)
    assert torch.allclose(pos[:3], pos2[:3]) and torch.allclose(logit[:3], logit2[:3])
    assert not torch.allclose(pos[3], pos2[3])


def test_component_lstm_is_torchs_lstm():
    """Each component is a standard 2-layer LSTM: nn.LSTM gives its output once the weights are copied
    over in nn.LSTM's gate order (i, f, g, o)."""
    env = envs.PlayroomEnv("mixture", "chasing")
    wm = tiny_model(env, hidden=16)
    inp, _ = wm.component_inputs(torch.rand(3, 6, envs.OBS_DIM), torch.randint(0, 9, (3, 5)))  # (K, B, T, n_in)
    k, H = 2, 16
    ref = torch.nn.LSTM(inp.shape[-1], H, num_layers=2, batch_first=True)

    def reorder(w):  # ours (in, 4H) in gate order (i, f, o, g) -> torch's (4H, in) in order (i, f, g, o)
        i, f, o, g = w.T.chunk(4)
        return torch.cat([i, f, g, o])

    with torch.no_grad():
        for layer in range(2):
            getattr(ref, f"weight_ih_l{layer}").copy_(reorder(wm.w_ih[layer][k]))
            getattr(ref, f"weight_hh_l{layer}").copy_(reorder(wm.w_hh[layer][k]))
            getattr(ref, f"bias_ih_l{layer}").copy_(reorder(wm.b[layer][k])[:, 0])
            getattr(ref, f"bias_hh_l{layer}").zero_()
        want = ref(inp[k])[0][:, -1]  # (B, H)
        assert torch.allclose(wm.lstm(inp)[k], want, atol=1e-6)


def windows_of(behavior, n=8, seed=0):
    v = envs.validation_set(behavior, n=n, seed=seed, T=40)
    starts = np.arange(40 + 1 - 6 + 1)
    x = v["obs"][:, starts[:, None] + np.arange(6)].reshape(-1, 6, envs.OBS_DIM)
    a = v["actions"][:, starts[:, None] + np.arange(5)].reshape(-1, 5)
    return torch.as_tensor(x), torch.as_tensor(a), v["quadrant"]


@pytest.mark.parametrize("mixture", [False, True])
def test_reward_positive_on_a_window_being_learned(mixture):
    env = envs.PlayroomEnv("mixture", "chasing")
    wm = tiny_model(env)
    sig = gp.GammaProgress(wm, gamma=0.9995, group_rate=0.0, mixture=mixture)
    opt = torch.optim.Adam(wm.parameters(), lr=1e-3)
    x, a, _ = windows_of("periodic")
    for _ in range(50):
        loss = wm.loss(x, a).sum(0).mean()
        opt.zero_grad(), loss.backward(), opt.step()
        sig.update(x, a)  # θ_old lags: ~97.5% θ_0 (ema), or θ_1..θ_50 weighed almost equally (mixture)
    r = sig.reward(x, a)
    assert r.shape == (len(x),) and r.mean() > 0 and (r > 0).float().mean() > 0.9


def test_world_model_fits_static_and_periodic_not_noise():
    env = envs.PlayroomEnv("mixture", "chasing")
    wm = tiny_model(env, hidden=64)
    opt = torch.optim.Adam(wm.parameters(), lr=1e-3)
    data = {b: windows_of(b) for b in ("static", "periodic", "noise")}
    held_out = {b: windows_of(b, seed=1) for b in data}

    def val():
        with torch.no_grad():
            return {b: wm.loss(x, a)[q].mean().item() for b, (x, a, q) in held_out.items()}

    before = val()
    x = torch.cat([d[0] for d in data.values()])
    a = torch.cat([d[1] for d in data.values()])
    g = torch.Generator().manual_seed(0)
    for _ in range(400):
        idx = torch.randint(len(x), (64,), generator=g)
        loss = wm.loss(x[idx], a[idx]).sum(0).mean()
        opt.zero_grad(), loss.backward(), opt.step()
    after = val()
    for b in ("static", "periodic"):
        assert after[b] < before[b] / 10, (b, before[b], after[b])
    assert after["noise"] > 3 * max(after["static"], after["periodic"])


def small_cfg(tmp_path, **kw):
    """A run of a few seconds, on one torch thread (train() sets cfg.threads, over conftest's one)."""
    base = dict(steps=600, prefill=200, eval_every=200, val_episodes=2, val_len=10, hidden=16, q_hidden=32,
                batch=16, out=str(tmp_path), name="run", quiet=True, threads=1)
    return dataclasses.replace(gp.Config(), **{**base, **kw})


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_n_step_target_on_a_hand_made_case():
    r = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    y = gp.n_step_target(r, torch.tensor([10.0, 8.0]), 0.5)
    assert torch.allclose(y, torch.tensor([1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 10, 0.125 * 8]))
    one = gp.n_step_target(r[:, :1], torch.tensor([10.0, 8.0]), 0.9)  # n = 1: DQN's r + d max Q'
    assert torch.equal(one, r[:, 0] + 0.9 * torch.tensor([10.0, 8.0]))


def test_replay_n_step_transitions_take_n_rewards_and_the_state_n_steps_on():
    buf = gp.Replay(10, 3, 4)
    for j in range(10):
        buf.add(np.full(3, j + 1, np.float32), j % 9, -1)  # obs[j] = j (obs[0] = 0)
    buf.rew[:] = np.arange(10) * 10
    s, a, r, s_next = buf.transitions(np.array([4, 6]), n=3)  # j = end - 1 = 3, 5
    assert s[:, ::3].tolist() == [[2, 3], [4, 5]] and a.tolist() == [3, 5]
    assert r.tolist() == [[30, 40, 50], [50, 60, 70]]
    assert s_next[:, ::3].tolist() == [[5, 6], [7, 8]]  # x_{j+n-1:j+n+1}
    assert buf.transitions(np.array([4]))[2].shape == (1, 1)


def test_the_first_update_comes_with_the_first_complete_window(tmp_path, monkeypatch):
    """With --prefill 0 the first round (reward, world-model and DQN update) comes at obs τ_in + τ_out - 1, the
    first moment a whole window x_{0:τ_in+τ_out} exists (Algorithm 1), and its batch holds that window only."""
    rounds, sample = [], gp.Run.sample_batch

    def spy(run):
        ends = sample(run)
        rounds.append((run.buf.n, ends.copy()))
        return ends

    monkeypatch.setattr(gp.Run, "sample_batch", spy)
    cfg = small_cfg(tmp_path, steps=12, prefill=0, update_every=1, eval_every=12, batch=4)
    gp.train(cfg)
    W = cfg.tau_in + cfg.tau_out
    assert rounds[0][0] == W - 1 and set(rounds[0][1]) == {W - 1}
    assert [n for n, _ in rounds] == list(range(W - 1, cfg.steps + 1))  # then one round per step
    assert min(e.min() for _, e in rounds) == W - 1 and all(e.max() <= n for n, e in rounds)


def test_end_to_end_outputs_resume_and_determinism(tmp_path):
    cfg = small_cfg(tmp_path, gif=True)
    summary = gp.train(cfg)
    out = tmp_path / "run"
    for f in ("config.json", "metrics.csv", "checkpoint.pt", "val_loss.png", "attention.png", "attention_bars.png",
              "summary.json", "seen.npz", "policy.gif"):
        assert (out / f).exists(), f
    rows = read_csv(out / "metrics.csv")
    assert [int(r["step"]) for r in rows] == [200, 400, 600]
    seen = gp.load_seen(out)  # the visible quadrant of every step; mixture: quadrant 2 holds the noise
    assert "final_val_chasing" in summary and len(seen) == 600
    assert summary["animate_noise_ratio"] == pytest.approx(np.sum(seen == 3) / max(np.sum(seen == 2), 1))
    # same seed -> same metrics (other than the wall-clock speed)
    gp.train(dataclasses.replace(cfg, name="again", gif=False))
    again = read_csv(tmp_path / "again" / "metrics.csv")
    drop = lambda rs: [{k: v for k, v in r.items() if not k.startswith("steps_per")} for r in rs]  # noqa: E731
    assert drop(rows) == drop(again)
    # resume: extend the finished 600-step run to 1000 steps; the step count continues
    gp.train(dataclasses.replace(cfg, steps=1000, resume=True, gif=False))
    resumed = read_csv(out / "metrics.csv")
    assert [int(r["step"]) for r in resumed] == [200, 400, 600, 800, 1000]
    assert drop(resumed[:3]) == drop(rows)


class KilledAt(gp.GammaProgress):
    """A signal that 'kills' the run (KeyboardInterrupt) at its n-th update."""

    def __init__(self, wm, gamma, n):
        super().__init__(wm, gamma)
        self.n, self.calls = n, 0

    def update(self, x, a):
        super().update(x, a)
        self.calls += 1
        if self.calls == self.n:
            raise KeyboardInterrupt


def test_resume_after_a_kill_matches_an_uninterrupted_run(tmp_path):
    full = gp.train(small_cfg(tmp_path, name="full", steps=800))
    with pytest.raises(KeyboardInterrupt):  # killed at step ~498, after the checkpoint at 400
        gp.train(small_cfg(tmp_path, name="cut", steps=800), make_signal=lambda wm, c: KilledAt(wm, c.gamma, 150))
    cut = gp.train(small_cfg(tmp_path, name="cut", steps=800, resume=True))
    a, b = read_csv(tmp_path / "full" / "metrics.csv"), read_csv(tmp_path / "cut" / "metrics.csv")
    assert [int(r["step"]) for r in b] == [200, 400, 600, 800]
    assert [r["val_chasing"] for r in a] == [r["val_chasing"] for r in b]
    assert full["share_q3_chasing"] == cut["share_q3_chasing"]


def test_nan_loss_stops_with_step_and_keeps_checkpoint(tmp_path):
    class Poison(gp.GammaProgress):
        def update(self, x, a):
            super().update(x, a)
            self.calls = getattr(self, "calls", 0) + 1
            if self.calls == 150:  # after the checkpoint at step 400 (updates every 2nd step from 200)
                with torch.no_grad():
                    next(self.theta_new.parameters()).fill_(float("nan"))

    cfg = dataclasses.replace(small_cfg(tmp_path), update_every=2)
    with pytest.raises(FloatingPointError, match=r"at step \d+"):
        gp.train(cfg, make_signal=lambda wm, c: Poison(wm, c.gamma))
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert ck["buffer"]["n"] == 400 and all(torch.isfinite(v).all() for v in ck["wm"].values())


@pytest.mark.parametrize("argv", [["--steps", "0"], ["--gamma", "1.5"], ["--world", "ocean"], ["--animate", "x"],
                                  ["--steps", "ten"], ["--val-len", "3"], ["--device", "tpu"],
                                  ["--animate", "peekaboo", "--val-len", "13"]])
def test_bad_cli_values_are_argparse_errors(argv, capsys):
    with pytest.raises(SystemExit) as e:
        gp.parse_config(argv)
    assert e.value.code == 2
    assert "error" in capsys.readouterr().err


def test_preset_paper_and_explicit_flags():
    cfg = gp.parse_config(["--preset", "paper", "--steps", "123"])
    assert cfg.steps == 123 and cfg.eval_every == gp.PRESETS["paper"]["eval_every"]
    assert gp.parse_config([]).steps == 20_000


@pytest.mark.parametrize("world,noise", [("mixture", [2]), ("noise", [0, 1, 2])])
def test_animate_noise_ratio_on_a_hand_made_seen_log(world, noise):
    """Figure 4's ratio: steps with the animate quadrant 3 in view over steps with any noise quadrant in view."""
    env = envs.PlayroomEnv(world, "chasing")
    assert [k for k, b in enumerate(env.quadrant_behaviors) if b == "noise"] == noise
    buf = gp.Replay(12, envs.OBS_DIM, 6)
    buf.seen[0] = 3  # the reset's observation: not an action's, not counted
    for seen in (3, 3, 0, 1, 2, 2, 3, -1, 3, 3, 1, 2):  # animate 5; quadrants 0, 1, 2: 1, 2, 3 steps
        buf.add(np.zeros(envs.OBS_DIM), 0, seen)
    row = gp.evaluate(gp.Config(), env, tiny_model(env), {}, buf, [])
    assert row["animate_noise_ratio"] == pytest.approx({"mixture": 5 / 3, "noise": 5 / 6}[world])
    buf = gp.Replay(3, envs.OBS_DIM, 6)
    for seen in (3, 3, -1):
        buf.add(np.zeros(envs.OBS_DIM), 0, seen)
    assert gp.evaluate(gp.Config(), env, tiny_model(env), {}, buf, [])["animate_noise_ratio"] == 2.0  # no noise step


def test_attention_differential():
    seen = np.array([3] * 500 + [0] * 500)
    d = gp.attention_differential(seen, window=500)
    assert d[0] == pytest.approx(1.0) and d[-1] == pytest.approx(-1 / 3)


def test_reward_scale_divides_by_running_rms():
    r = np.array([2.0, -2.0, 4.0, 1.0])
    out = gp.RewardScale(0.5).normalize(r.copy())
    sq = np.array([2.0, 2.0 + 0.5 * (4 - 2.0), 3.0 + 0.5 * (16 - 3.0), 9.5 + 0.5 * (1 - 9.5)])  # EMA of r² from 0
    assert np.allclose(out, r / np.sqrt(sq / (1 - 0.5 ** np.arange(1, 5))))  # Adam's bias correction
    big = gp.RewardScale(0.01).normalize(1000.0 * r)
    assert np.allclose(big, gp.RewardScale(0.01).normalize(r))  # scale-free
    assert np.array_equal(gp.RewardScale(0.0).normalize(r), r)  # off


def test_reward_scale_divides_the_first_rewards_by_their_own_rms():
    rate = gp.Config().reward_norm
    assert gp.RewardScale(rate).normalize(np.array([-3.0])).tolist() == pytest.approx([-1.0])  # r / |r|
    # after a zero reward (γ-Progress's first round, where θ_old = θ_new) the scale is the RMS of both,
    # |r| / √2, not the uncorrected EMA's √rate |r| (a reward ~32x too large)
    assert gp.RewardScale(rate).normalize(np.array([0.0, 3.0]))[1] == pytest.approx(np.sqrt(2), rel=1e-3)
    # nor is it the first reward's alone: ~ the RMS of all rewards so far while n << 1 / rate
    out = gp.RewardScale(rate).normalize(np.array([10.0, 1.0, 1.0, 1.0]))
    assert out[-1] == pytest.approx(1 / np.sqrt(103 / 4), rel=1e-2)


def test_gaze_habits():
    buf = gp.Replay(8, envs.OBS_DIM, 6)
    for a, seen in [(0, 3), (0, 3), (7, -1), (0, 2), (8, 3), (1, -1), (0, 3), (7, 3)]:
        buf.add(np.zeros(envs.OBS_DIM), a, seen)
    buf.seen[0] = 3  # obs 0..8 seen: 3 3 3 -1 2 3 -1 3 3 -> visits of 3, 1, 2 steps
    h = gp.gaze_habits(buf)
    assert h["animate_visit_steps"] == pytest.approx(2.0)
    # actions taken from obs with quadrant 3 in view: obs 0, 1, 2, 5, 7 -> actions 0, 0, 7, 1, 7
    assert h["animate_stay_frac"] == pytest.approx(2 / 5) and h["animate_jump96_frac"] == pytest.approx(2 / 5)
    assert h["held_windows"] == 0  # no 6 consecutive steps on one quadrant
    buf = gp.Replay(8, envs.OBS_DIM, 3)
    for seen in (3, 3, 3, 3, -1, -1, -1, 2):
        buf.add(np.zeros(envs.OBS_DIM), 0, seen)
    assert gp.gaze_habits(buf)["held_windows"] == 2  # (3, 3, 3) twice; nothing in view does not count


def test_a_checkpoint_written_by_the_script_resumes_from_the_library(tmp_path):
    # the checkpoint must hold plain data, not classes pickled as __main__.Replay
    flags = ["--steps", "300", "--prefill", "100", "--eval-every", "100", "--val-episodes", "1", "--val-len", "8",
             "--hidden", "8", "--q-hidden", "16", "--batch", "8", "--out", str(tmp_path), "--name", "s", "--quiet",
             "--threads", "1"]
    subprocess.run([sys.executable, "gamma_progress.py", *flags], check=True, cwd=ROOT, capture_output=True)
    cfg = gp.parse_config(flags + ["--steps", "400", "--resume"])
    gp.train(cfg)
    assert [int(r["step"]) for r in read_csv(tmp_path / "s" / "metrics.csv")] == [100, 200, 300, 400]


# -- Algorithm 1 as printed (--preset printed) -------------------------------------------------------
def test_preset_printed_composes_with_paper_and_rejects_unknown_names(capsys):
    cfg = gp.parse_config(["--preset", "printed,paper"])
    assert (cfg.group_rate, cfg.reward_norm, cfg.update_every, cfg.updates, cfg.eps_per_step) == (0.0, 0.0, 1, 1, 1e-4)
    assert cfg.absolute_pos and cfg.steps == gp.PRESETS["paper"]["steps"]
    assert gp.parse_config(["--preset", "printed", "--update-every", "4"]).update_every == 4
    with pytest.raises(SystemExit):
        gp.parse_config(["--preset", "printd"])
    assert "unknown preset 'printd'" in capsys.readouterr().err
    assert gp.GammaProgress(tiny_model(envs.PlayroomEnv())).group_rate == gp.Config().group_rate


def test_printed_epsilon_falls_by_0001_per_step_to_0():
    cfg = dataclasses.replace(gp.Config(), **gp.PRESETS["printed"])
    assert gp.epsilon(cfg, 0) == 1.0 and gp.epsilon(cfg, 2500) == pytest.approx(0.75)
    assert gp.epsilon(cfg, 9_900) == pytest.approx(0.01) and gp.epsilon(cfg, 10_000) == pytest.approx(0.0, abs=1e-12)
    assert gp.epsilon(cfg, 100_000) == 0.0  # no floor: Algorithm 1 states none
    assert gp.epsilon(gp.Config(), 100_000) == pytest.approx(0.05)  # our schedule keeps its floor


@pytest.mark.parametrize("flag", [f.name for f in dataclasses.fields(gp.Config) if f.type in (bool, "bool")])
def test_every_boolean_flag_has_an_off_switch_that_beats_a_preset(flag, monkeypatch):
    dash = flag.replace("_", "-")
    monkeypatch.setitem(gp.PRESETS, "all_on", {flag: True})
    assert getattr(gp.parse_config(["--preset", "all_on"]), flag) is True
    assert getattr(gp.parse_config(["--preset", "all_on", f"--no-{dash}"]), flag) is False
    assert getattr(gp.parse_config([f"--no-{dash}", "--preset", "all_on"]), flag) is False  # wherever it stands
    monkeypatch.setitem(gp.PRESETS, "all_off", {flag: False})
    assert getattr(gp.parse_config(["--preset", "all_off", f"--{dash}"]), flag) is True


def test_preset_printed_with_no_absolute_pos_predicts_displacements():
    cfg = gp.parse_config(["--preset", "printed", "--no-absolute-pos"])
    assert not cfg.absolute_pos and cfg.group_rate == 0.0  # the rest of the preset stays
    assert gp.world_model(envs.PlayroomEnv(), cfg).displacement
    assert not gp.world_model(envs.PlayroomEnv(), gp.parse_config(["--preset", "printed"])).displacement


def test_printed_first_update_comes_at_the_first_complete_window(tmp_path, monkeypatch):
    """--preset printed: no prefill; the first round comes when τ_in + τ_out observations exist."""
    firsts, sample = [], gp.Run.sample_batch
    monkeypatch.setattr(gp.Run, "sample_batch", lambda run: firsts.append(run.buf.n + 1) or sample(run))
    flags = ["--preset", "printed", "--steps", "20", "--eval-every", "20", "--val-episodes", "1", "--val-len", "8",
             "--hidden", "8", "--q-hidden", "16", "--batch", "4", "--threads", "1", "--quiet", "--out", str(tmp_path)]
    cfg = gp.parse_config(flags)
    gp.train(cfg)
    assert firsts[0] == cfg.tau_in + cfg.tau_out  # observations obs[0..n] when the first batch is drawn


@pytest.mark.parametrize("bounded", [False, True])
def test_printed_world_model_predicts_absolute_positions(bounded):
    """Displacement and absolute outputs of the same weights differ by the last input position: added to the
    output (unbounded) or to its atanh before the squash (bounded)."""
    env = envs.PlayroomEnv()
    ref = tiny_model(env)
    disp = gp.ComponentWorldModel(**{**ref.init_args, "bounded": bounded})
    absolute = gp.ComponentWorldModel(**{**disp.init_args, "displacement": False})
    disp.load_state_dict(ref.state_dict()), absolute.load_state_dict(ref.state_dict())  # the same weights
    x, a = torch.rand(3, 6, envs.OBS_DIM) * 0.9, torch.randint(0, 9, (3, 5))
    with torch.no_grad():
        (p_d, l_d), (p_a, l_a) = disp(x, a), absolute(x, a)
    last = x[:, 3, :2 * envs.N_SLOTS].unflatten(-1, (envs.N_SLOTS, 2))[:, disp.slot_idx].permute(1, 0, 2, 3)
    last = last[:, :, None].expand_as(p_d)
    if bounded:
        assert torch.allclose(torch.atanh(p_d / disp.pos_scale) - torch.atanh(p_a / disp.pos_scale), torch.atanh(last),
                              atol=1e-4)
    else:
        assert torch.allclose(p_d - p_a, last * disp.pos_scale, atol=1e-5)
    assert torch.equal(l_d, l_a)


@pytest.mark.parametrize("displacement", [True, False])
def test_bounded_outputs_stay_in_the_room_on_inputs_of_any_magnitude(displacement):
    """Positions within ±pos_scale (the room: the observation's positions lie in (-1, 1)) and mask logits within
    ±LOGIT_BOUND on random inputs up to 1e6 times the observations' scale, so the loss of a window stays under
    τ_out S ((2 · 2 pos_scale)² + L + log 2); the unbounded model (--no-bounded) leaves both ranges."""
    env = envs.PlayroomEnv()
    torch.manual_seed(0)
    bounded = gp.ComponentWorldModel(env.groups, envs.N_SLOTS, envs.OBS_DIM, 4, 2, 16, pos_scale=envs.ROOM_HALF,
                                     n_actions=9, displacement=displacement)
    torch.manual_seed(0)
    raw = gp.ComponentWorldModel(**{**bounded.init_args, "bounded": False})
    with torch.no_grad():
        for wm in (bounded, raw):  # output weights grown large, as training can grow them
            wm.w2.mul_(100), wm.b2.mul_(100)
    L, R, N = gp.ComponentWorldModel.LOGIT_BOUND, envs.ROOM_HALF, envs.N_SLOTS
    g = torch.Generator().manual_seed(0)
    for scale in (1.0, 1e2, 1e4, 1e6):
        x, a = torch.randn(32, 6, envs.OBS_DIM, generator=g) * scale, torch.randint(0, 9, (32, 5), generator=g)
        y = x.clone()  # the same input window, an output window inside the room with 0/1 masks
        y[:, 4:] = torch.rand(32, 2, envs.OBS_DIM, generator=g) * 2 - 1
        y[:, 4:, 2 * N:3 * N] = (y[:, 4:, 2 * N:3 * N] > 0).float()
        with torch.no_grad():
            (pos, logit), loss = bounded(x, a), bounded.loss(y, a)
        assert pos.abs().max() <= R and logit.abs().max() <= L and torch.isfinite(loss).all()
        assert loss.max() <= 2 * 2 * (2 * (2 * R) ** 2 + L + math.log(2))  # τ_out = 2 frames, S <= 2 agents
    with torch.no_grad():
        raw_pos, raw_logit = raw(x, a)
    assert raw_pos.abs().max() > R and raw_logit.abs().max() > L  # what the bound prevents


def test_bounded_displacement_of_zero_copies_the_last_position():
    """d = 0 predicts the last input frame's position, as the unbounded displacement does."""
    env = envs.PlayroomEnv()
    wm = tiny_model(env)
    with torch.no_grad():
        wm.w2.zero_(), wm.b2.zero_()  # every output 0: d = 0, logit 0
        x, a = torch.rand(3, 6, envs.OBS_DIM) * 1.4 - 0.7, torch.randint(0, 9, (3, 5))  # positions within ±0.7
        pos, logit = wm(x, a)
    last = x[:, 3, :2 * envs.N_SLOTS].unflatten(-1, (envs.N_SLOTS, 2))[:, wm.slot_idx].permute(1, 0, 2, 3)
    assert torch.allclose(pos, last[:, :, None].expand_as(pos) * wm.pos_scale, atol=1e-5) and not logit.any()


def test_printed_rewards_are_eq6_per_window_stored_at_collection_one_update_per_step(tmp_path, monkeypatch):
    calls, updates = [], []
    real_reward, real_update = gp.GammaProgress.reward, gp.GammaProgress.update

    def reward(self, x, a):
        out = real_reward(self, x, a)
        with torch.no_grad():  # Eq. 6: -c = L(θ_old) - L(θ_new), per window, summed over k
            want = (self.theta_old.loss(x, a) - self.theta_new.loss(x, a)).sum(0)
        calls.append((len(x), out.clone(), want))
        return out

    monkeypatch.setattr(gp.GammaProgress, "reward", reward)
    monkeypatch.setattr(gp.GammaProgress, "update", lambda self, *a: updates.append(1) or real_update(self, *a))
    cfg = dataclasses.replace(small_cfg(tmp_path, steps=300), **gp.PRESETS["printed"])
    gp.train(cfg)
    W = cfg.tau_in + cfg.tau_out
    assert cfg.prefill == 0 and all(n == 1 for n, _, _ in calls)  # one window per env step, rewarded when collected
    assert all(torch.allclose(out, want, atol=1e-6) for _, out, want in calls)
    assert len(updates) == len(calls) == cfg.steps - (W - 1) + 1  # one world-model update per env step from obs W - 1
    stored = torch.load(os.path.join(tmp_path, "run", "checkpoint.pt"), weights_only=False)["buffer"]["rew"]
    rewards = torch.cat([out for _, out, _ in calls]).numpy()
    assert np.allclose(stored[W - 2:cfg.steps], rewards)  # every window's reward, not rescaled


# -- the core pieces copy out alone ---------------------------------------------------------------------
CORE = (gp.split_obs, gp.ComponentWorldModel, gp.world_model_loss, gp.paired_loss, gp.Signal, gp.GammaProgress,
        gp.frozen_copy, gp.ema)


def copied(pieces, tmp_path, monkeypatch, name):
    """The pieces' source in a module `name` that imports only math, pickle, numpy and torch."""
    import importlib.util
    import inspect
    header = ("import math\nimport pickle\n\nimport numpy as np\nimport torch\nimport torch.nn as nn\n"
              "import torch.nn.functional as F\n\n\n")
    src = header + "\n\n".join(inspect.getsource(piece) for piece in pieces)
    assert not re.search(r"\bimport\b(?!.*\b(math|pickle|numpy|torch)\b)|\b(envs|gp|cfg)\.", src)  # numpy, torch only
    (tmp_path / f"{name}.py").write_text(src)
    spec = importlib.util.spec_from_file_location(name, tmp_path / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, mod)  # as an import registers it (frozen_copy pickles)
    spec.loader.exec_module(mod)
    return mod


def test_gamma_progress_and_the_world_model_run_copied_into_a_module_of_their_own(tmp_path, monkeypatch):
    """GammaProgress + ComponentWorldModel and what they use, copied by their source into a module that
    imports only numpy and torch (room size and actions passed in as arguments), give a reward and an update,
    and the same numbers as the repository's classes."""
    core = copied(CORE, tmp_path, monkeypatch, "awml_core")

    def run(mod):  # two groups (one agent, two agents), 3 actions, positions in units of 5
        torch.manual_seed(0)
        wm = mod.ComponentWorldModel([[0], [1, 2]], n_slots=3, obs_dim=3 * 3 + 2, tau_in=2, tau_out=2, hidden=8,
                                     pos_scale=5.0, n_actions=3)
        sig = mod.GammaProgress(wm, gamma=0.9, group_rate=0.0)
        g = torch.Generator().manual_seed(1)
        x, a = torch.rand(4, 4, 11, generator=g), torch.randint(0, 3, (4, 3), generator=g)  # (B, W, D), (B, W - 1)
        x[..., 6:9] = (x[..., 6:9] > 0.5).float()  # masks m
        first = sig.reward(x, a)  # θ_old = θ_new = θ_0: no progress
        opt = torch.optim.Adam(wm.parameters(), lr=1e-2)
        for _ in range(20):
            loss = wm.loss(x, a).sum(0).mean()
            opt.zero_grad(), loss.backward(), opt.step()
            sig.update(x, a)  # Eq. 5
        return first, sig.reward(x, a)

    first, r = run(core)
    assert torch.equal(first, torch.zeros(4)) and r.shape == (4,) and r.mean() > 0  # θ_new has learned more
    ref_first, ref_r = run(gp)
    assert torch.equal(first, ref_first) and torch.equal(r, ref_r)


def test_the_replay_and_the_dqn_update_run_copied_into_a_module_of_their_own(tmp_path, monkeypatch):
    dqn = copied((gp.mlp, gp.QNetwork, gp.RecurrentQNetwork, gp.n_step_target, gp.dqn_update, gp.Replay), tmp_path,
                 monkeypatch, "awml_dqn")
    buf = dqn.Replay(20, 3, 4, memory=dqn.RecurrentQNetwork.memory)  # 20 steps of 3-dim observations, windows of 4
    for j in range(20):
        buf.add(np.full(3, j + 1, np.float32), j % 2, -1)
    buf.rew[:] = 1.0
    torch.manual_seed(0)
    q, q_target = dqn.QNetwork(3, 8, 2), dqn.QNetwork(3, 8, 2)
    opt = torch.optim.Adam(q.parameters(), lr=1e-2)
    s, a, r, s_next = map(torch.as_tensor, buf.transitions(np.array([5, 9, 12]), n=2))
    losses = [dqn.dqn_update(q, q_target, opt, s, a, r, s_next, 0.5) for _ in range(50)]
    assert r.shape == (3, 2) and losses[-1] < losses[0]
    q, q_target = dqn.RecurrentQNetwork(3, 8, 2), dqn.RecurrentQNetwork(3, 8, 2)  # with memory (R2D2's replay)
    opt = torch.optim.Adam(q.parameters(), lr=1e-2)
    seq = tuple(map(torch.as_tensor, buf.sequences(np.array([5, 9, 12]), unroll=3, n=2)))
    losses = [dqn.dqn_update(q, q_target, opt, s, a, r, s_next, 0.5, seq) for _ in range(50)]
    assert losses[-1] < losses[0]

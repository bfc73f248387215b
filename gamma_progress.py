"""γ-Progress Active World Model Learning (Kim et al., ICML 2020, arXiv:2007.07853), all of it in this file.

Read with the paper: Section 4 (Eq. 3-6), Section 5 and Algorithm 1.
A curious agent at the centre of the Playroom (envs.py) rotates its gaze; a world model of one
LSTM component per behaviour group I_k learns to predict the agents it sees; a DQN controller is
rewarded by γ-Progress, L(θ_old) - L(θ_new), where θ_old is an exponential moving average of θ_new:
Eq. 5 started at θ_old = θ_0 (--theta-old mixture: Eq. 4's mixture of θ_1..θ_k, without θ_0's remnant).
By default that progress is averaged per group before it is credited (--group-rate), and the DQN replays
every window with its reward recomputed under the signal's current state, for every signal alike
(--q-reward; neither is in the paper, docs/awml.md shows why); --preset printed runs Algorithm 1 as printed
(PRESETS lists what it changes).

Run: python gamma_progress.py                       (mixture world, chasing, 20k steps, a few minutes on a CPU)
     python gamma_progress.py --animate reaching --seed 1 --gif
     python gamma_progress.py --preset printed         (Algorithm 1 as printed; --preset printed,paper at scale)
"""
import argparse
import csv
import dataclasses
import json
import math
import os
import pickle
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from tqdm import tqdm

import envs

# -- config ----------------------------------------------------------------------------------------


def arg(default, help, **kw):
    """A Config field with its --help text (and argparse extras such as choices)."""
    return field(default=default, metadata={"help": help, **kw})


@dataclass
class Config:
    world: str = arg("mixture", "Playroom world (Section 3): mixture = static, periodic, noise, animate; "
                                "noise = three noise behaviours + animate", choices=tuple(envs.WORLDS))
    animate: str = arg("chasing", "the animate behaviour of quadrant 3 (Section 3)", choices=envs.ANIMATE)
    stochastic: bool = arg(False, "the stochastic variants of the behaviours (Section 3)")
    steps: int = arg(20_000, "environment steps (Algorithm 1's k)")
    seed: int = arg(0, "seeds numpy, torch and the env")
    gamma: float = arg(0.9995, "γ of Eq. 5: θ_old <- γ θ_old + (1-γ) θ_new after every world-model update")
    theta_old: str = arg("ema", "θ_old as Eq. 5 started at θ_old = θ_0, which keeps γ^k of the random init (ema), "
                                "or Eq. 4's mixture of θ_1..θ_k, weights γ^(k-i) normalised to sum 1 (mixture); "
                                "see docs/awml.md", choices=("ema", "mixture"))
    group_rate: float = arg(0.01, "per-group progress (not in the paper, see docs/awml.md): reward Σ_k f_k ρ_k, ρ_k an "
                                  "EMA of component k's progress (Eq. 6) at this rate per window, f_k the share of "
                                  "the window's output frames that show group k (0: Eq. 6 per window, as printed)")
    tau_in: int = arg(4, "τ_in: the world model's input window x_{t-τin:t} (steps, Section 4)")
    tau_out: int = arg(2, "τ_out: the world model's output window x_{t:t+τout} (steps, Section 4)")
    hidden: int = arg(64, "LSTM and MLP width of each component network ω_θk (Section 5)")
    wm_lr: float = arg(1e-3, "η_ω: the world model's Adam step size (Algorithm 1)")
    batch: int = arg(64, "windows in the batch b_j ~ B that the world model and the DQN share (Algorithm 1)")
    buffer: int = arg(0, "buffer B: sample b_j from the most recent N steps (0: all of them)")
    update_every: int = arg(4, "env steps per round of M updates (1: every step, as printed; docs/awml.md shows why 4)")
    updates: int = arg(1, "M: world-model and DQN updates per round (Algorithm 1's for j = 1..M)")
    q_hidden: int = arg(512, "width of the controller Q_φ's 2-layer MLP (Section 5: 512)")
    q_lr: float = arg(1e-4, "η_Q: the DQN's Adam step size (Algorithm 1)")
    q_discount: float = arg(0.9, "discount of the controller's return of curiosity rewards (DQN)")
    q_nstep: int = arg(1, "n-step DQN return (1: the one-step DQN of Algorithm 1; not in the paper)")
    controller: str = arg("dqn", "the controller Q_φ: the paper's MLP on x_{t-2:t} (dqn), or that MLP also reading a "
                                 "GRU's state over the whole observation stream (memory; stored state and unroll as "
                                 "R2D2; not in the paper, see docs/awml.md)", choices=("dqn", "memory"))
    unroll: int = arg(16, "--controller memory: observations replayed through the GRU from its stored state before "
                          "each replayed transition (backpropagated through; R2D2's burn-in, with gradients)")
    q_loss: str = arg("huber", "the DQN's loss on the TD error: Huber (Mnih et al. 2015), or its square (mse; not in the "
                               "paper: a rare large TD error, such as the first visits to a peekaboo that pays, then "
                               "moves Q by its size, not by at most 1)", choices=("huber", "mse"))
    target_every: int = arg(250, "DQN updates between syncs of the target Q-network (Mnih et al. 2015)")
    eps_start: float = arg(1.0, "ε-greedy(Q_φ, ε) of Algorithm 1: initial ε")
    eps_end: float = arg(0.05, "ε-greedy: final ε (the floor of both schedules; printed: 0, Algorithm 1 states none)")
    eps_decay: float = arg(0.2, "ε-greedy: fraction of the run over which ε falls linearly (our schedule)")
    eps_per_step: float = arg(0.0, "Algorithm 1's ε <- ε - this per env step, floored at --eps-end (printed: 0.0001, "
                                   "floor 0); 0: the --eps-decay schedule")
    absolute_pos: bool = arg(False, "the world model predicts absolute positions (default: displacements from the "
                                    "last input frame, our choice; Appendix E is missing)")
    bounded: bool = arg(True, "bounded world-model outputs (not in the paper, see docs/awml.md): positions squashed into "
                              "the room by tanh, mask logits soft-clipped to ±10 (--no-bounded: raw linear outputs)")
    q_reward: str = arg("current", "the DQN replays a window with its reward recomputed by the signal's score under its "
                                   "current state, over the same running RMS (current; every signal alike), or as "
                                   "stored when it was collected (stored, Algorithm 1)", choices=("current", "stored"))
    reward_mask_weight: float = arg(1.0, "weight of the mask cross-entropy inside the L of the progress reward "
                                         "(1: the paper's L; 0: positions only)")
    reward_norm: float = arg(1e-3, "divide rewards by their running RMS, an EMA of this rate per step (0: off; "
                                   "not in the paper)")
    prefill: int = arg(500, "uniform random steps before the first update (0: the first update comes with the first "
                            "complete window, τ_in + τ_out observations, as in Algorithm 1; not in the paper)")
    eval_every: int = arg(1000, "steps between evaluations (validation loss L_μ of Section 6, attention) "
                                "and checkpoints")
    val_episodes: int = arg(8, "validation trajectories μ per behaviour (Section 6)")
    val_len: int = arg(40, "steps per validation trajectory")
    device: str = arg("auto", "auto | cpu | cuda", choices=("auto", "cpu", "cuda"))
    threads: int = arg(2, "torch CPU threads (2: 237 vs 203 steps/s on an idle 2-core laptop; use 1 when other jobs run)")
    name: str = arg("", "run name (default: <world>_<animate>[_stoch]_s<seed>)")
    out: str = arg("runs/gamma_progress", "parent folder of the run folder")
    resume: bool = arg(False, "continue the run in the run folder from its checkpoint")
    quiet: bool = arg(False, "no progress bar")
    gif: bool = arg(False, "save a first-person + top-down GIF of the learned policy at the end")
    preset: str = arg("", "'paper': the paper's scale; 'printed': Algorithm 1 as printed; 'printed,paper' both "
                          "(flags given explicitly still win, --no-X included)")


PRESETS = {
    # Paper scale: Figure 3 evaluates every 5000 steps; the total is in the missing Appendix E (our choice).
    "paper": dict(steps=200_000, eval_every=5000, hidden=128, update_every=1),
    # Algorithm 1 as printed: Eq. 6 per window (no per-group averaging), the reward stored when the
    # window is collected, no reward normalisation, M = 1 world-model and DQN update per env step from
    # the first complete window on (no prefill), ε <- ε - 0.0001 per step with no floor (none is printed;
    # ε stays at 0 from step 10,000), absolute positions, raw (unbounded) outputs. Unseen inputs stay
    # zero-filled: the paper fills them with the model's own prediction c̃, but does not say whether a
    # replayed window keeps the c̃ of the model that collected it or gets the current model's (Appendix E
    # is missing); not implemented.
    "printed": dict(group_rate=0.0, q_reward="stored", reward_norm=0.0, update_every=1, updates=1, prefill=0,
                    eps_per_step=1e-4, eps_end=0.0, absolute_pos=True, bounded=False),
}

# -- world model (Section 5) ----------------------------------------------------------------------
# x_t = (x_ext, x_aux, x_ego) from the env's encoding oracle; x_ext = (c_t, m_t) per agent slot.
# An unseen agent's slot carries zeros with m = 0 (what the env reports). The paper feeds the model's
# own previous prediction c̃ instead; we do not, because replayed windows would then depend on the
# model that was current when they were collected, and the mask already tells the LSTM "missing".


def split_obs(x, n_slots):
    """x (..., D) -> c (..., n_slots, 2), m (..., n_slots), rest (..., D - 3 n_slots) = (x_aux, x_ego)."""
    c = x[..., :2 * n_slots].unflatten(-1, (n_slots, 2))
    return c, x[..., 2 * n_slots:3 * n_slots], x[..., 3 * n_slots:]


class ComponentWorldModel(nn.Module):
    """The world model ω_θ = {ω_θk}: one component network per group I_k (Section 5), each a
    2-layer LSTM over the input window followed by a 2-layer MLP that also sees the future actions.
    All K components run in one batched pass (their weights are stacked along a leading K axis and
    multiplied with torch.bmm), so K small networks cost about as much as one.

    groups: K lists of slot indices (I_k), each padded to S = max |I_k| slots with a validity mask.
    n_slots: N agent slots of x_ext; obs_dim: D = 3 N + |x_aux| + |x_ego| (split_obs's layout).
    pos_scale: multiplies the observation's positions (the room's half side: metres); n_actions: the
      controller's discrete actions, fed one-hot. displacement: positions are predicted as offsets from
      the last input frame (default) or absolute. bounded (default; not in the paper): positions lie in
      (-pos_scale, pos_scale), where the observation's positions lie in (-1, 1) (the room), and mask
      logits in (-LOGIT_BOUND, LOGIT_BOUND), on any input, so no loss can grow without bound.
    forward(x, a): x (B, τ_in + τ_out, D) observation windows, a (B, τ_in + τ_out - 1) int64 actions
      (a[:, j] leads from x[:, j] to x[:, j + 1]). Returns positions (K, B, τ_out, S, 2), in the
      observation's units times pos_scale, and mask logits (K, B, τ_out, S) for x[:, τ_in:].
    loss(x, a) -> (K, B): Section 5's L per component and window.
    """

    # L of the soft clip L tanh(z / L) on the mask logits: a wrong mask costs at most ~L = 10 nats per agent
    # and frame, and the clip's floor, log(1 + e^-L) = 4.5e-5 per agent and frame, is under 1% of the
    # smallest loss our tables report (0.027 per window, chasing: 2 agents x 2 frames).
    LOGIT_BOUND = 10.0

    def __init__(self, groups, n_slots, obs_dim, tau_in, tau_out, hidden=64, *, pos_scale, n_actions,
                 displacement=True, bounded=True):
        super().__init__()
        self.init_args = dict(groups=groups, n_slots=n_slots, obs_dim=obs_dim, tau_in=tau_in, tau_out=tau_out,
                              hidden=hidden, pos_scale=pos_scale, n_actions=n_actions, displacement=displacement,
                              bounded=bounded)
        self.displacement, self.bounded = displacement, bounded
        K, S = len(groups), max(len(g) for g in groups)
        idx = torch.tensor([g + [g[0]] * (S - len(g)) for g in groups])  # (K, S) padded with a real slot
        self.register_buffer("slot_idx", idx)
        self.register_buffer("slot_valid", torch.tensor([[j < len(g) for j in range(S)] for g in groups]).float())
        self.n_slots, self.tau_in, self.tau_out = n_slots, tau_in, tau_out
        self.pos_scale, self.n_actions = pos_scale, n_actions
        rest = obs_dim - 3 * n_slots
        n_in, H = 3 * S + rest + n_actions, hidden

        def stacked(*shape, fan_in):  # K independent weight tensors, PyTorch's default uniform init
            return nn.Parameter(torch.empty(K, *shape).uniform_(-1 / math.sqrt(fan_in), 1 / math.sqrt(fan_in)))

        self.w_ih = nn.ParameterList([stacked(n_in, 4 * H, fan_in=H), stacked(H, 4 * H, fan_in=H)])
        self.w_hh = nn.ParameterList([stacked(H, 4 * H, fan_in=H), stacked(H, 4 * H, fan_in=H)])
        self.b = nn.ParameterList([stacked(1, 4 * H, fan_in=H), stacked(1, 4 * H, fan_in=H)])
        n_mlp = H + (tau_out - 1) * n_actions
        self.w1, self.b1 = stacked(n_mlp, H, fan_in=n_mlp), stacked(1, H, fan_in=n_mlp)
        self.w2, self.b2 = stacked(H, tau_out * S * 3, fan_in=H), stacked(1, tau_out * S * 3, fan_in=H)

    def component_inputs(self, x, a):
        """Per-component LSTM inputs (K, B, τ_in, n_in) and future one-hot actions (B, (τ_out-1)·A)."""
        c, m, rest = split_obs(x[:, :self.tau_in], self.n_slots)  # (B, τ_in, N, 2), (B, τ_in, N), (B, τ_in, R)
        onehot = F.one_hot(a, self.n_actions).float()  # (B, τ_in + τ_out - 1, A)
        K, S = self.slot_idx.shape
        ck = c[:, :, self.slot_idx].permute(2, 0, 1, 3, 4).flatten(3)  # (K, B, τ_in, 2S)
        mk = m[:, :, self.slot_idx].permute(2, 0, 1, 3)  # (K, B, τ_in, S)
        shared = torch.cat([rest, onehot[:, :self.tau_in]], -1).expand(K, -1, -1, -1)  # (K, B, τ_in, R + A)
        return torch.cat([ck, mk, shared], -1), onehot[:, self.tau_in:].flatten(1)

    def lstm(self, inp):
        """The K 2-layer LSTMs of Section 5 over inputs (K, B, T, n_in); returns the last step's hidden state (K, B, H)."""
        K, B, T, _ = inp.shape
        H = self.w_hh[0].shape[1]
        seq = inp
        for layer in range(2):  # the input projection of all steps in one bmm
            gx = torch.bmm(seq.flatten(1, 2), self.w_ih[layer]).unflatten(1, (B, T)) + self.b[layer][:, :, None]
            h = c = gx.new_zeros(K, B, H)  # (K, B, H)
            outs = []
            for gx_t in gx.unbind(2):  # unbind and split, not indexing: their backward does not zero-fill gx
                ifo, g = torch.baddbmm(gx_t, h, self.w_hh[layer]).split([3 * H, H], -1)  # gates (i, f, o), g
                i, f, o = torch.sigmoid(ifo).chunk(3, -1)  # one sigmoid for three gates, (K, B, H) each
                c = f * c + i * torch.tanh(g)
                h = o * torch.tanh(c)
                outs.append(h)
            seq = torch.stack(outs, 2)  # (K, B, T, H)
        return h

    def forward(self, x, a):
        inp, future = self.component_inputs(x, a)  # (K, B, τ_in, n_in), (B, (τ_out-1)·A)
        K, S = self.slot_idx.shape
        z = torch.cat([self.lstm(inp), future.expand(K, -1, -1)], -1)  # (K, B, H + (τ_out-1)·A)
        z = torch.relu(torch.baddbmm(self.b1, z, self.w1))
        y = torch.baddbmm(self.b2, z, self.w2).unflatten(-1, (self.tau_out, -1, 3))  # (K, B, τ_out, S, 3)
        d, logit = y[..., :2], y[..., 2]  # (K, B, τ_out, S, 2), (K, B, τ_out, S)
        # Positions are predicted as a displacement from the last input frame's (masked) position: our
        # choice (Appendix E is missing); it lets the LSTM spend its capacity on motion, not on copying.
        last = inp[:, :, -1, :2 * S].unflatten(-1, (S, 2))[:, :, None] if self.displacement else 0.0  # (K, B, 1, S, 2)
        if not self.bounded:  # raw linear outputs
            return (last + d) * self.pos_scale, logit
        # Bounded (our choice, not in the paper): tanh keeps positions in the room however far the input lies
        # from anything trained on; the displacement is added before the squash (d = 0 still copies the last
        # position). The mask logits are soft-clipped to ±L, so a confident wrong mask costs at most ~L.
        u = torch.atanh(last.clamp(-0.999, 0.999)) if self.displacement else 0.0  # the last position, unsquashed
        L = self.LOGIT_BOUND
        return torch.tanh(u + d) * self.pos_scale, L * torch.tanh(logit / L)

    def targets(self, x):
        """Ground truth for the output window: positions (K, B, τ_out, S, 2) scaled, masks (K, B, τ_out, S)."""
        c, m, _ = split_obs(x[:, self.tau_in:], self.n_slots)
        return (c[:, :, self.slot_idx].permute(2, 0, 1, 3, 4) * self.pos_scale,
                m[:, :, self.slot_idx].permute(2, 0, 1, 3))

    def loss(self, x, a, ce_weight=1.0):
        """Section 5's L per component and window, (K, B): for the output window t' and the agents i of
        I_k, Σ_t' Σ_i m_t',i ||ĉ_t',i - c_t',i||² + L_ce(m̂_t',i, m_t',i) (ce_weight scales L_ce)."""
        pos, logit = self(x, a)
        c, m = self.targets(x)
        return world_model_loss(pos, logit, c, m, self.slot_valid, ce_weight)


def world_model_loss(pos, logit, c, m, slot_valid, ce_weight=1.0):
    """Section 5: masked squared position error plus mask cross-entropy, summed over the output window
    and the group's agents. pos, c (K, B, τ_out, S, 2); logit, m (K, B, τ_out, S); slot_valid (K, S)
    marks real agents (padding contributes nothing). Returns (K, B)."""
    se = ((pos - c) ** 2).sum(-1) * m  # an unseen agent's position is not scored
    ce = F.binary_cross_entropy_with_logits(logit, m, reduction="none")
    return ((se + ce_weight * ce) * slot_valid[:, None, None]).sum((2, 3))


def paired_loss(wm_a, wm_b, x, a, ce_weight=1.0):
    """(wm_a.loss(x, a), wm_b.loss(x, a)) in one batched pass: the two models' K components are stacked
    into 2K, which costs about one pass (the per-op overhead dominates at these sizes). Returns (K, B) twice."""
    state_b = wm_b.state_dict()
    both = {name: torch.cat([t, state_b[name]]) for name, t in wm_a.state_dict().items()}  # (2K, ...)
    pos, logit = torch.func.functional_call(wm_a, both, (x, a))  # (2K, B, τ_out, S, 2), (2K, B, τ_out, S)
    c, m = wm_a.targets(x)
    loss = world_model_loss(pos, logit, torch.cat([c, c]), torch.cat([m, m]), both["slot_valid"], ce_weight)
    return loss.chunk(2)


# -- curiosity signal: γ-Progress (Eq. 4-6) -----------------------------------------------------------


class Signal:
    """What Algorithm 1 asks of a curiosity signal (γ-Progress here; δ-Progress, RND, Disagreement,
    Adversarial and Random in baselines.py). x (B, W, D) observation windows, W = τ_in + τ_out, and
    a (B, W - 1) int64 actions, a[:, j] leading from x[:, j] to x[:, j + 1]; every reward is (B,).

    reward(x, a)     the reward of freshly collected windows; may update running statistics.
    score(x, a)      the reward of replayed windows under the signal's current state; no side effects
                     (with --q-reward current the DQN's reward for every replayed window, whatever the signal).
    before_update()  just before each world-model step θ_new <- θ_new - η_ω ∇L(θ_new, b_j).
    update(x, a)     just after it, on the same batch b_j (γ-Progress: Eq. 5).
    trains_controller  False: the controller is never trained and the gaze stays uniform (Random).
    state_dict() / load_state_dict(state)  the signal's state, as plain data, for checkpoints.
    """

    trains_controller = True

    def reward(self, x, a):
        return self.score(x, a)

    def score(self, x, a):
        raise NotImplementedError

    def before_update(self):
        pass

    def update(self, x, a):
        pass

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


class GammaProgress(Signal):
    """γ-Progress (Eq. 4-6). θ_old follows θ_new by the EMA of Eq. 5 after every world-model update,
    started at θ_old = θ_0 (mixture=True: Eq. 4's mixture of θ_1..θ_k, its weights normalised to sum 1;
    see decay). The controller's cost is c = L(θ_new) - L(θ_old) on the latest window (Eq. 6), so its
    reward is L(θ_old) - L(θ_new), summed over the components k.

    world_model: θ_new, a ComponentWorldModel (any module with loss(x, a, ce_weight) -> (K, B),
    targets(x) -> (positions, masks (K, B, τ_out, S)) and slot_valid (K, S) will do).
    ce_weight: weight of the mask cross-entropy inside L. group_rate > 0 (not in the paper): per-group
    progress, reward = Σ_k f_k ρ_k, where f_k is the share of the window's output frames that show group k
    and ρ_k an EMA (rate group_rate per window) of component k's progress on the windows that show it, as
    in region-based learning progress (Oudeyer et al. 2007).
    """

    def __init__(self, world_model, gamma=0.9995, ce_weight=1.0, group_rate=0.01, mixture=False):
        self.theta_new, self.gamma, self.ce_weight = world_model, gamma, ce_weight
        self.theta_old = frozen_copy(world_model)  # θ_old starts at θ_new = θ_0
        self.mixture, self.k = mixture, 0  # k: world-model updates so far
        self.group_rate = group_rate
        self.rho = world_model.slot_valid.new_zeros(len(world_model.slot_valid))  # ρ_k (K,), on the model's device

    @torch.no_grad()
    def progress(self, x, a):
        """-c of Eq. 6 per component, L(θ_old) - L(θ_new): (K, B)."""
        old, new = paired_loss(self.theta_old, self.theta_new, x, a, self.ce_weight)
        return old - new

    @torch.no_grad()
    def reward(self, x, a):
        progress = self.progress(x, a)  # (K, B)
        if not self.group_rate:
            return progress.sum(0)  # Eq. 6: -c, summed over k
        f = self.frames_shown(x)  # (K, B)
        shown = (f > 0).float()
        n = shown.sum(1)  # (K,) windows that show group k
        mean = (progress * shown).sum(1) / n.clamp(min=1)
        self.rho += (1 - (1 - self.group_rate) ** n) * (mean - self.rho)  # n EMA steps towards the mean
        return (f * self.rho[:, None]).sum(0)  # Σ_k f_k ρ_k

    @torch.no_grad()
    def score(self, x, a):
        """The reward without updating ρ: Eq. 6, or Σ_k f_k ρ_k under the current ρ. f_k is fixed by the
        window, but ρ_k moves; replaying old windows with the ρ of their time keeps crediting a group for
        progress it no longer makes, and the controller locks on to it (docs/awml.md)."""
        if not self.group_rate:
            return self.progress(x, a).sum(0)
        return (self.frames_shown(x) * self.rho[:, None]).sum(0)

    def frames_shown(self, x):
        """f_k: the share of the window's output frames that show group k's agents, (K, B)."""
        return self.theta_new.targets(x)[1].amax(-1).mean(-1)

    @torch.no_grad()
    def update(self, x, a):
        self.k += 1
        ema(self.theta_old, self.theta_new, self.decay())  # Eq. 5: θ_old <- γ θ_old + (1-γ) θ_new

    def decay(self):
        """Eq. 5's γ for update k. Started at θ_0, Eq. 5 keeps γ^k of the random init (8.7% after 4,876
        updates at γ = 0.9995, enough to dominate L(θ_old)). Eq. 4 sums θ_1..θ_k only; read as a mixture
        (weights summing to 1) it is Eq. 5 at the rate (1-γ) / (1-γ^k), Adam's bias correction: θ_old = θ_1
        after the first update, and the rate tends to 1-γ."""
        if not self.mixture:
            return self.gamma
        return 1 - ((1 - self.gamma) / (1 - self.gamma ** self.k) if self.gamma < 1 else 1 / self.k)

    def state_dict(self):
        return {"theta_old": self.theta_old.state_dict(), "rho": self.rho, "k": self.k}

    def load_state_dict(self, state):
        self.theta_old.load_state_dict(state["theta_old"])
        self.rho, self.k = state["rho"], state["k"]


def frozen_copy(model):
    """A copy of the module with its own weights, not trained by autograd (θ_old)."""
    copy = pickle.loads(pickle.dumps(model))
    return copy.requires_grad_(False)


@torch.no_grad()
def ema(slow, fast, gamma):
    """Eq. 5 on every parameter: slow <- γ slow + (1-γ) fast."""
    for p_slow, p_fast in zip(slow.parameters(), fast.parameters()):
        p_slow.mul_(gamma).add_(p_fast, alpha=1 - gamma)


# -- controller (DQN, Section 5) ----------------------------------------------------------------------


def mlp(n_in, hidden, n_out):
    """A 2-layer ReLU MLP. (B, n_in) -> (B, n_out)."""
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, n_out))


class QNetwork(nn.Module):
    """π_φ's Q-values: a 2-layer MLP (Section 5: 512 units) on x_{t-2:t}, the last two observations.
    s (B, 2 obs_dim) -> (B, n_actions)."""

    def __init__(self, obs_dim, hidden, n_actions):
        super().__init__()
        self.net = mlp(2 * obs_dim, hidden, n_actions)

    def forward(self, s):
        return self.net(s)


class RecurrentQNetwork(nn.Module):
    """Q_φ with memory (--controller memory; not in the paper): a GRU (Cho et al. 2014) reads the observation
    stream, h_t = GRU(x_t, h_{t-1}) from h_{-1} = 0, and the paper's MLP reads x_{t-2:t} and h_t, so what the
    last two frames do not show (a peekaboo that hid three steps ago) can still set the value of staying.
    s (B, 2 obs_dim), h (B, M) -> (B, n_actions)."""

    memory = 128  # M, the width of the GRU state (our choice)

    def __init__(self, obs_dim, hidden, n_actions):
        super().__init__()
        self.gru = nn.GRUCell(obs_dim, self.memory)
        self.net = mlp(2 * obs_dim + self.memory, hidden, n_actions)

    def forward(self, s, h):
        return self.net(torch.cat([s, h], 1))

    def step(self, x, h):
        """h_t = GRU(x_t, h_{t-1}). x (B, obs_dim), h (B, M) -> (B, M)."""
        return self.gru(x, h)

    def unroll(self, xs, valid, h0):
        """The states after each observation of xs (B, T, obs_dim) from h0 (B, M); a step with valid (B, T)
        False (before the stream's start) keeps the state. -> (B, T, M)."""
        h, out = h0, []
        for t in range(xs.shape[1]):
            h = torch.where(valid[:, t, None], self.gru(xs[:, t], h), h)
            out.append(h)
        return torch.stack(out, 1)


def n_step_target(r, v_next, discount):
    """y = Σ_{i<n} d^i r_i + d^n v_next, the n-step return (Sutton 1988; n = 1: DQN's r + d max Q').
    r (B, n), v_next (B,) -> (B,)."""
    n = r.shape[1]
    return (r * discount ** torch.arange(n, device=r.device)).sum(1) + discount ** n * v_next


def dqn_update(q, q_target, opt, s, a, r, s_next, discount, seq=None, loss_fn=F.smooth_l1_loss):
    """One DQN step (Mnih et al. 2015) with Huber loss (or loss_fn); the task is continual, so no terminal flags.
    s, s_next (B, 2D) with s_next n steps after s; a (B,) int64; r (B, n). For a RecurrentQNetwork, seq =
    (xs (B, U + n, D), valid, h0) is the replayed stream x_{j-U+1..j+n} from the stored state h_{j-U}: each
    network unrolls it (R2D2, Kapturowski et al. 2019), Q_φ for h_j, the target for h_{j+n}. Returns the loss."""
    n = r.shape[1]
    with torch.no_grad():
        h_next = () if seq is None else (q_target.unroll(*seq)[:, -1],)  # h_{j+n}
        y = n_step_target(r, q_target(s_next, *h_next).max(1).values, discount)
    h = () if seq is None else (q.unroll(*(v[:, :-n] for v in seq[:2]), seq[2])[:, -1],)  # h_j: the U steps up to j
    loss = loss_fn(q(s, *h).gather(1, a[:, None]).squeeze(1), y)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return loss.item()


class Replay:
    """One buffer B shared by the world model and the controller (Algorithm 1): the observation
    stream obs[0..n], actions act[j] (obs[j] -> obs[j+1]), the reward of act[j] (fixed when it was
    computed, as in Algorithm 1), the visible quadrant after each step (for attention) and, for a controller with
    memory, its state h[j] after reading obs[j] (as computed while acting)."""

    def __init__(self, steps, obs_dim, window, memory=0):
        self.obs = np.zeros((steps + 1, obs_dim), np.float32)
        self.h = np.zeros((steps + 1, memory), np.float32)
        self.act = np.zeros(steps, np.int64)
        self.rew = np.zeros(steps, np.float32)
        self.seen = np.full(steps + 1, -1, np.int8)  # visible quadrant at obs j (-1: none)
        self.n, self.window = 0, window  # obs[0..n] are filled

    def grow(self, steps):
        """Make room for `steps` steps in all (a resumed run may be extended)."""
        extra = steps - len(self.act)
        if extra > 0:
            self.obs = np.concatenate([self.obs, np.zeros((extra, self.obs.shape[1]), np.float32)])
            self.h = np.concatenate([self.h, np.zeros((extra, self.h.shape[1]), np.float32)])
            self.act = np.concatenate([self.act, np.zeros(extra, np.int64)])
            self.rew = np.concatenate([self.rew, np.zeros(extra, np.float32)])
            self.seen = np.concatenate([self.seen, np.full(extra, -1, np.int8)])

    def add(self, obs, action, seen):
        self.act[self.n] = action
        self.n += 1
        self.obs[self.n], self.seen[self.n] = obs, seen

    def windows(self, ends):
        """Windows ending at obs `ends` (B,): x (B, W, D), a (B, W - 1)."""
        t = ends[:, None] + np.arange(1 - self.window, 1)
        return self.obs[t], self.act[t[:, :-1]]

    def transitions(self, ends, n=1):
        """n-step DQN transitions j = end - 1: s = x_{j-1:j+1}, a_j, r (B, n) = r_j..r_{j+n-1},
        s' = x_{j+n-1:j+n+1} (flattened pairs; ends + n - 1 <= self.n)."""
        j = ends - 1
        s = np.concatenate([self.obs[np.maximum(j - 1, 0)], self.obs[j]], 1)  # at j = 0 the controller saw obs 0 twice
        s_next = np.concatenate([self.obs[j + n - 1], self.obs[j + n]], 1)
        return s, self.act[j], self.rew[j[:, None] + np.arange(n)], s_next

    def sequences(self, ends, unroll, n=1):
        """What a recurrent Q_φ replays for transitions j = end - 1: xs (B, U + n, D) = x_{j-U+1..j+n}, valid (B,
        U + n) (False before obs 0) and h0 (B, M) = the stored h[j-U] (0 where j - U < 0: the stream's start)."""
        t = (ends - 1)[:, None] + np.arange(1 - unroll, n + 1)  # (B, U + n)
        h0 = np.where((t[:, :1] > 0), self.h[np.maximum(t[:, 0] - 1, 0)], 0).astype(np.float32)
        return self.obs[np.maximum(t, 0)], t >= 0, h0


class RewardScale:
    """Divides rewards by their running root mean square: an EMA of r² at rate `rate` per reward, started
    at 0 and divided by 1 - (1 - rate)^n after n rewards (Adam's bias correction, Kingma & Ba 2015), so
    early rewards are divided by the RMS of the rewards so far, neither by √rate of it nor by the first
    reward alone. The paper is silent on reward scale; ours shrinks ~100x over a run as θ_old catches up
    (early on L(θ_old) is large everywhere), which would leave the DQN with stale, early-scale Q-values.
    rate 0: rewards as they are."""

    def __init__(self, rate):
        self.rate, self.sq, self.n = rate, 0.0, 0  # EMA of r², rewards seen

    def rms(self):
        return math.sqrt(self.sq / (1 - (1 - self.rate) ** self.n))  # bias-corrected

    def divide(self, r):
        """r divided by the current scale, without updating it."""
        return r / (self.rms() + 1e-8) if self.rate and self.n else r

    def normalize(self, r):  # r (N,) in collection order
        if not self.rate:
            return r
        out = np.empty_like(r)
        for i, ri in enumerate(r):
            self.sq += self.rate * (float(ri) ** 2 - self.sq)
            self.n += 1
            out[i] = ri / (self.rms() + 1e-8)
        return out


# -- Algorithm 1 --------------------------------------------------------------------------------------


Q_LOSSES = {"huber": F.smooth_l1_loss, "mse": F.mse_loss}


def gamma_signal(world_model, cfg):
    return GammaProgress(world_model, cfg.gamma, cfg.reward_mask_weight, cfg.group_rate, cfg.theta_old == "mixture")


def epsilon(cfg, t):
    if cfg.eps_per_step:  # Algorithm 1: ε <- ε - 0.0001 at every step (floored at --eps-end: printed 0)
        return max(cfg.eps_start - cfg.eps_per_step * t, cfg.eps_end)
    frac = min(t / max(cfg.eps_decay * cfg.steps, 1.0), 1.0)
    return cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)


def train(cfg, make_signal=gamma_signal, method="gamma"):
    """AWML (Algorithm 1) with the curiosity signal `make_signal(world_model, cfg)` (a Signal); writes the
    run folder and returns the final summary dict. baselines.py calls this with its own signals."""
    run = Run(cfg, make_signal, method)  # Initialize θ_new, θ_old, φ, B (or resume them from checkpoint.pt)
    wm, signal, q, buf, W = run.wm, run.signal, run.q, run.buf, cfg.tau_in + cfg.tau_out
    bar = tqdm(range(buf.n, cfg.steps), disable=cfg.quiet, initial=buf.n, total=cfg.steps, desc=method,
               unit="step", dynamic_ncols=True)
    for t in bar:  # for k = 1, 2, ...
        # Update policy: π_φ <- ε-greedy(Q_φ, ε); sample (x, a) ~ π_φ and place it in the buffer B
        action = run.act(epsilon(cfg, t))
        obs, _, _, _, info = run.env.step(action)
        buf.add(obs, action, info["visible_quadrant"])
        # the first window x_{0:W} is complete at obs W - 1 (Algorithm 1 updates from then on; --prefill waits)
        if buf.n >= max(cfg.prefill, W - 2 + cfg.q_nstep) and buf.n % cfg.update_every == 0:
            # c = L(θ_new) - L(θ_old) for the windows collected since the last round. The models only
            # change in update rounds, so computing them here in one batch equals computing them per step.
            ends = np.arange(run.rewarded + 1, buf.n + 1)
            x, a = map(run.tensor, buf.windows(ends))
            buf.rew[ends - 1] = run.reward_scale.normalize(signal.reward(x, a).cpu().numpy())
            run.rewarded = buf.n
            for _ in range(cfg.updates):  # for j = 1..M
                b = run.sample_batch()  # sample batch b_j ~ B (window ends)
                x, a = map(run.tensor, buf.windows(b))
                loss = wm.loss(x, a).sum(0).mean()  # L(θ_new, b_j), summed over the components k
                run.wm_loss = run.check_finite(loss.item())  # a NaN stops the run, its checkpoint kept
                signal.before_update()  # δ-Progress keeps θ_{k-1}
                run.wm_opt.zero_grad(set_to_none=True)
                loss.backward()
                run.wm_opt.step()  # θ_new <- θ_new - η_ω ∇L(θ_new, b_j)
                signal.update(x, a)  # γ-Progress: θ_old <- γ θ_old + (1-γ) θ_new (Eq. 5)
                if signal.trains_controller:  # φ <- DQN(φ, b_j, η_Q)
                    s_j, a_j, r_j, s_next_j = map(run.tensor, buf.transitions(b, cfg.q_nstep))  # r_j (B, n): as paid
                    if cfg.q_reward == "current":  # every signal: b_j rescored now (not in the paper)
                        r_j = run.replayed_rewards(b)
                    seq = run.replayed_stream(b)  # --controller memory: x_{j-U+1..j+n} from h_{j-U} (else None)
                    run.q_loss = dqn_update(q, run.q_target, run.q_opt, s_j, a_j, r_j, s_next_j, cfg.q_discount, seq,
                                            Q_LOSSES[cfg.q_loss])
                    run.n_q_updates += 1
                    if run.n_q_updates % cfg.target_every == 0:
                        run.q_target.load_state_dict(q.state_dict())
        if buf.n % cfg.eval_every == 0 or buf.n == cfg.steps:
            row = run.log_and_checkpoint(epsilon(cfg, t))  # L_μ(θ_new), attention; metrics.csv, checkpoint.pt
            bar.set_postfix(val_animate=f"{row['val_' + cfg.animate]:.3f}", ratio=f"{row['animate_noise_ratio']:.2f}")
    bar.close()
    return run.finish()


# Algorithm 1's set-up, acting, resume and logging, which train calls.


class Run:
    """What Algorithm 1 keeps between steps: the env, θ_new and its optimiser, the signal (holding θ_old),
    Q_φ with its target and optimiser, the buffer B, and the bookkeeping a checkpoint restores.
    Initialize θ_new, θ_old, φ and B; with cfg.resume, continue the run in the run folder from its
    checkpoint. Writes config.json."""

    def __init__(self, cfg, make_signal, method):
        torch.set_num_threads(cfg.threads)
        self.cfg, self.method, self.device, self.out = cfg, method, pick_device(cfg.device), run_dir(cfg)
        os.makedirs(self.out, exist_ok=True)
        self.ckpt_path = os.path.join(self.out, "checkpoint.pt")
        self.env = env = envs.PlayroomEnv(cfg.world, cfg.animate, cfg.stochastic)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.wm = world_model(env, cfg).to(self.device)
        self.wm_opt = adam(self.wm.parameters(), cfg.wm_lr)
        self.signal = make_signal(self.wm, cfg)
        self.memory = cfg.controller == "memory" and self.signal.trains_controller
        net = RecurrentQNetwork if self.memory else QNetwork
        self.q, self.q_target = (net(envs.OBS_DIM, cfg.q_hidden, int(env.action_space.n)).to(self.device)
                                 for _ in range(2))
        self.q_target.load_state_dict(self.q.state_dict())
        self.q_opt = adam(self.q.parameters(), cfg.q_lr)
        memory = RecurrentQNetwork.memory if self.memory else 0  # the GRU states B keeps
        self.buf = Replay(cfg.steps, envs.OBS_DIM, cfg.tau_in + cfg.tau_out, memory)
        self.val = validation_windows(env, cfg)  # Section 6's μ
        self.reward_scale = RewardScale(cfg.reward_norm)
        self.metrics, self.n_q_updates, self.wm_loss, self.q_loss = [], 0, float("nan"), float("nan")
        self.rewarded = self.buf.window - 2  # rewards are known for windows ending at obs <= rewarded (none yet)
        if cfg.resume and os.path.exists(self.ckpt_path):
            self.resume(torch.load(self.ckpt_path, weights_only=False))
        else:
            obs, info = env.reset(seed=cfg.seed)
            self.buf.obs[0], self.buf.seen[0] = obs, info["visible_quadrant"]
        with open(os.path.join(self.out, "config.json"), "w") as f:
            json.dump({**dataclasses.asdict(cfg), "method": method}, f, indent=1)
        self.clock = (self.buf.n, time.perf_counter(), time.process_time())  # for steps/s

    def tensor(self, x):
        return torch.as_tensor(x, device=self.device)

    @torch.no_grad()
    def act(self, eps):
        """a_t ~ π_φ: ε-greedy on Q_φ(x_{t-2:t}) (with memory: and h_t, stored in B whatever the action);
        uniform for a signal that trains no controller."""
        buf, h = self.buf, ()
        if self.memory:  # h_t = GRU(x_t, h_{t-1}), h_{-1} = 0
            h_prev = self.tensor(buf.h[buf.n - 1] if buf.n else np.zeros(self.q.memory, np.float32))
            h = (self.q.step(self.tensor(buf.obs[buf.n])[None], h_prev[None]),)  # (1, M)
            buf.h[buf.n] = h[0][0].cpu().numpy()
        if not self.signal.trains_controller or self.rng.random() < eps:
            return int(self.rng.integers(self.env.action_space.n))
        s = np.concatenate([buf.obs[max(buf.n - 1, 0)], buf.obs[buf.n]])  # (2 D,)
        return int(self.q(self.tensor(s)[None], *h).argmax())

    def sample_batch(self):
        """b_j ~ B: cfg.batch window ends, uniform over the buffer (its last cfg.buffer steps if set), each
        with the cfg.q_nstep steps after it in the buffer."""
        cfg, buf = self.cfg, self.buf
        first = buf.window - 1  # the first window ends at obs W - 1
        lo = max(first, buf.n - cfg.buffer + 1) if cfg.buffer else first
        return self.rng.integers(lo, buf.n + 2 - cfg.q_nstep, cfg.batch)

    def check_finite(self, loss):
        if not math.isfinite(loss):
            raise FloatingPointError(f"world-model loss is {loss} at step {self.buf.n}; "
                                     f"last checkpoint kept in {self.ckpt_path}")
        return loss

    def replayed_rewards(self, ends):
        """r (B, n): the signal's score of the n = cfg.q_nstep windows after each replayed transition (ends
        (B,) window ends) over the current reward scale: the DQN's rewards under --q-reward current."""
        scores = [self.signal.score(*map(self.tensor, self.buf.windows(ends + i))) for i in range(self.cfg.q_nstep)]
        return self.reward_scale.divide(torch.stack(scores, 1))

    def replayed_stream(self, ends):
        """--controller memory: the replayed stream of each transition (Replay.sequences as tensors), else None."""
        if not self.memory:
            return None
        return tuple(map(self.tensor, self.buf.sequences(ends, self.cfg.unroll, self.cfg.q_nstep)))

    def checkpoint(self):
        """Everything a resumed run needs, as plain data (state dicts, arrays), plus the env object."""
        return dict(wm=self.wm.state_dict(), wm_opt=self.wm_opt.state_dict(), signal=self.signal.state_dict(),
                    q=self.q.state_dict(), q_target=self.q_target.state_dict(), q_opt=self.q_opt.state_dict(),
                    buffer=vars(self.buf), env=self.env, metrics=self.metrics, n_q_updates=self.n_q_updates,
                    rewarded=self.rewarded, reward_scale=vars(self.reward_scale), rng=self.rng.bit_generator.state,
                    torch_rng=torch.get_rng_state())

    def resume(self, ck):
        for name in ("wm", "wm_opt", "signal", "q", "q_target", "q_opt"):
            getattr(self, name).load_state_dict(ck[name])
        self.env, self.metrics, self.n_q_updates, self.rewarded = ck["env"], ck["metrics"], ck["n_q_updates"], ck["rewarded"]
        vars(self.buf).update(ck["buffer"]), vars(self.reward_scale).update(ck["reward_scale"])
        self.buf.grow(self.cfg.steps)  # a resumed run may be extended
        self.rng.bit_generator.state = ck["rng"]
        torch.set_rng_state(ck["torch_rng"])

    def log_and_checkpoint(self, eps):
        """One evaluation row, appended to metrics.csv, and a checkpoint (atomic: temp file + rename)."""
        buf, (t0, wall, cpu) = self.buf, self.clock
        row = evaluate(self.cfg, self.env, self.wm, self.val, buf, self.metrics)
        row.update(step=buf.n, epsilon=eps, wm_loss=self.wm_loss, q_loss=self.q_loss,
                   steps_per_s=(buf.n - t0) / (time.perf_counter() - wall),
                   steps_per_cpu_s=(buf.n - t0) / (time.process_time() - cpu))  # robust to other jobs
        self.metrics.append(row)
        write_metrics(self.out, self.metrics)
        torch.save(self.checkpoint(), self.ckpt_path + ".tmp")
        os.replace(self.ckpt_path + ".tmp", self.ckpt_path)  # a killed run never leaves half a checkpoint
        return row

    def finish(self):
        """The summary (summary.json), figures, the attention log (seen.npz) and, with --gif, the policy GIF."""
        summary = summarize(self.cfg, self.metrics, self.buf, self.env)
        plot_run(self.out, self.cfg, self.metrics, self.buf, self.env)
        with open(os.path.join(self.out, "summary.json"), "w") as f:
            json.dump(summary, f, indent=1)
        save_seen(self.out, self.buf.seen[1:self.buf.n + 1])
        if self.cfg.gif:
            save_policy_gif(os.path.join(self.out, "policy.gif"), self.cfg, self.q, self.device)
        return summary


def save_seen(out, seen):
    """The attention log: the visible quadrant after every step (T,) int8, compressed (gazes repeat, ~5x)."""
    np.savez_compressed(os.path.join(out, "seen.npz"), seen=seen)


def load_seen(out):
    """The attention log of run folder `out` (runs written before compression hold seen.npy)."""
    path = os.path.join(out, "seen.npz")
    return np.load(path)["seen"] if os.path.exists(path) else np.load(os.path.join(out, "seen.npy"))


def world_model(env, cfg):
    """θ_new for the Playroom env: one component per behaviour group I_k of env.groups."""
    return ComponentWorldModel(env.groups, envs.N_SLOTS, envs.OBS_DIM, cfg.tau_in, cfg.tau_out, cfg.hidden,
                               pos_scale=envs.ROOM_HALF, n_actions=int(env.action_space.n),
                               displacement=not cfg.absolute_pos, bounded=cfg.bounded)


def run_dir(cfg):
    name = cfg.name or f"{cfg.world}_{cfg.animate}{'_stoch' if cfg.stochastic else ''}_s{cfg.seed}"
    return os.path.join(cfg.out, name)


def pick_device(name):
    if name == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device is available")
    return torch.device("cuda" if name == "cuda" or (name == "auto" and torch.cuda.is_available()) else "cpu")


def adam(params, lr):
    """Adam with the fused kernel: one update per step costs ~10% less than the per-tensor loop here."""
    return torch.optim.Adam(params, lr=lr, fused=True)


# -- evaluation and plots -------------------------------------------------------------------------------


def validation_windows(env, cfg):
    """Section 6's μ: per behaviour in this world, every window of its validation trajectories
    (envs.validation_set) and the component k that scores it."""
    val = {}
    for beh in dict.fromkeys(env.quadrant_behaviors):
        v = envs.validation_set(beh, cfg.stochastic, cfg.val_episodes, seed=10_000 + cfg.seed, T=cfg.val_len)
        W = cfg.tau_in + cfg.tau_out
        starts = np.arange(v["obs"].shape[1] - W + 1)
        x = v["obs"][:, starts[:, None] + np.arange(W)].reshape(-1, W, envs.OBS_DIM)
        a = v["actions"][:, starts[:, None] + np.arange(W - 1)].reshape(-1, W - 1)
        val[beh] = (torch.as_tensor(x), torch.as_tensor(a), v["quadrant"])
    return val


@torch.no_grad()
def evaluate(cfg, env, wm, val, buf, metrics):
    """L_μ(θ_new) per behaviour, attention shares (last interval and total), the animate/noise attention
    ratio of Figure 4, and the mean curiosity reward per visible quadrant."""
    device = next(wm.parameters()).device
    row = {f"val_{beh}": wm.loss(x.to(device), a.to(device))[q].mean().item() for beh, (x, a, q) in val.items()}
    last = metrics[-1]["step"] if metrics else 0
    seen_all, seen_last = buf.seen[1:buf.n + 1], buf.seen[last + 1:buf.n + 1]
    behs = env.quadrant_behaviors
    for k in range(4):
        row[f"share_q{k}_{behs[k]}"] = float(np.mean(seen_last == k))
        row[f"total_share_q{k}"] = float(np.mean(seen_all == k))
        r = buf.rew[last:buf.n][seen_last == k]
        row[f"reward_q{k}"] = float(r.mean()) if len(r) else float("nan")
    noise_q = [k for k in range(4) if behs[k] == "noise"]
    row["animate_noise_ratio"] = float(np.sum(seen_all == 3) / max(np.isin(seen_all, noise_q).sum(), 1))
    return row


def write_metrics(out, metrics):
    with open(os.path.join(out, "metrics.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(metrics[0]))
        w.writeheader()
        w.writerows(metrics)


def summarize(cfg, metrics, buf, env):
    """End performance (mean of the last 5 validation losses, Figure 3) and attention totals."""
    last5 = metrics[-5:]
    seen = buf.seen[1:buf.n + 1]
    out = {f"final_val_{b}": float(np.mean([m[f"val_{b}"] for m in last5])) for b in dict.fromkeys(env.quadrant_behaviors)}
    out.update({f"share_q{k}_{b}": float(np.mean(seen == k)) for k, b in enumerate(env.quadrant_behaviors)})
    out["animate_noise_ratio"] = metrics[-1]["animate_noise_ratio"]
    out.update(gaze_habits(buf))
    out["steps_per_s"], out["steps_per_cpu_s"] = metrics[-1]["steps_per_s"], metrics[-1]["steps_per_cpu_s"]
    return out


def gaze_habits(buf):
    """How the controller looks at the animate quadrant 3: mean visit length (consecutive steps in view)
    and which actions it takes while quadrant 3 is in view (stay, ±96° jumps); and held_windows, the
    number of world-model windows with one quadrant in view throughout (what the validation cases hold)."""
    seen, act = buf.seen[:buf.n + 1], buf.act[:buf.n]
    w = np.lib.stride_tricks.sliding_window_view(seen[1:], buf.window)  # (n - W + 1, W)
    in3 = np.concatenate([[0], (seen == 3).astype(int), [0]])
    starts, ends = np.flatnonzero(np.diff(in3) == 1), np.flatnonzero(np.diff(in3) == -1)
    a3 = act[seen[:buf.n] == 3]  # actions taken from an observation with quadrant 3 in view
    return {"animate_visit_steps": float(np.mean(ends - starts)) if len(starts) else 0.0,
            "animate_stay_frac": float(np.mean(a3 == 0)) if len(a3) else 0.0,
            "animate_jump96_frac": float(np.mean(a3 >= 7)) if len(a3) else 0.0,
            "held_windows": int(((w == w[:, :1]).all(1) & (w[:, 0] >= 0)).sum())}


def attention_differential(seen, window=500):
    """Figure 4's time series: 500-step moving average of 'animate (quadrant 3) in view' minus the mean
    of the same for the other three quadrants. seen (T,) visible quadrant -> (T - window + 1,)."""
    ind = (seen[:, None] == np.arange(4)).astype(float)  # (T, 4)
    kernel = np.ones(window) / window
    avg = np.stack([np.convolve(ind[:, k], kernel, "valid") for k in range(4)], 1)
    return avg[:, 3] - avg[:, :3].mean(1)


def plot_run(out, cfg, metrics, buf, env):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    steps = [m["step"] for m in metrics]
    fig, ax = plt.subplots(figsize=(6, 4))
    for beh in dict.fromkeys(env.quadrant_behaviors):
        ax.plot(steps, [m[f"val_{beh}"] for m in metrics], label=beh, lw=2 if beh == cfg.animate else 1)
    ax.set(yscale="log", xlabel="env step", ylabel="validation loss L_μ(θ_new)", title=f"{cfg.world} world")
    ax.legend()
    fig.tight_layout(), fig.savefig(os.path.join(out, "val_loss.png"), dpi=100), plt.close(fig)
    seen = buf.seen[1:buf.n + 1]
    if len(seen) >= 500:
        d = attention_differential(seen)
        x = np.arange(len(d)) + 500
        fig, ax = plt.subplots(figsize=(6, 3))
        ax.plot(x, d, color="k", lw=1)
        ax.fill_between(x, 0, d, where=d > 0, color="purple", alpha=0.4, label="animate preference")
        ax.axhline(0, color="gray", lw=0.5)
        ax.set(xlabel="env step", ylabel="animate - others", title="attention differential (500-step window)")
        ax.legend(loc="upper right")
        fig.tight_layout(), fig.savefig(os.path.join(out, "attention.png"), dpi=100), plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3))
    labels = [f"q{k} {b}" for k, b in enumerate(env.quadrant_behaviors)] + ["none"]
    ax.bar(labels, [np.mean(seen == k) for k in range(4)] + [np.mean(seen == -1)], color=["C0", "C1", "C2", "C3", "gray"])
    ax.set(ylabel="share of steps in view", title="cumulative attention")
    fig.tight_layout(), fig.savefig(os.path.join(out, "attention_bars.png"), dpi=100), plt.close(fig)


@torch.no_grad()
def save_policy_gif(path, cfg, q, device, steps=150):
    env = envs.PlayroomEnv(cfg.world, cfg.animate, cfg.stochastic, render_mode="rgb_array")
    prev, _ = env.reset(seed=cfg.seed + 1)
    obs, frames = prev, [env.render()]
    h = torch.zeros(1, RecurrentQNetwork.memory, device=device)
    for _ in range(steps):
        s = torch.as_tensor(np.concatenate([prev, obs]), device=device)[None]
        if isinstance(q, RecurrentQNetwork):
            h = q.step(s[:, obs.size:], h)
        action = int((q(s, h) if isinstance(q, RecurrentQNetwork) else q(s)).argmax())
        prev, (obs, *_) = obs, env.step(action)
        frames.append(env.render())
    envs.save_gif(frames, path)


# -- command line and main ----------------------------------------------------------------------------


def preset_values(preset, presets=PRESETS):
    """The field values of a comma-separated list of presets, later ones winning ('' -> {})."""
    names = [n for n in preset.split(",") if n]
    unknown = [n for n in names if n not in presets]
    if unknown:
        raise ValueError(f"unknown preset {unknown[0]!r}; allowed: {', '.join(presets)} (comma-separated)")
    return {k: v for n in names for k, v in presets[n].items()}


def check(cfg):
    """Impossible configs, as one message (None if fine)."""
    problems = [f"--{k.replace('_', '-')} must be >= {lo}" for k, lo in
                (("steps", 1), ("tau_in", 1), ("tau_out", 1), ("hidden", 1), ("batch", 1), ("update_every", 1),
                 ("updates", 1), ("q_hidden", 1), ("q_nstep", 1), ("target_every", 1), ("eval_every", 1),
                 ("val_episodes", 1), ("threads", 1), ("buffer", 0), ("prefill", 0), ("unroll", 1))
                if getattr(cfg, k) < lo]
    problems += [f"--{k.replace('_', '-')} must be in [0, 1]" for k in ("gamma", "group_rate", "eps_start", "eps_end",
                                                                        "eps_decay", "q_discount", "eps_per_step")
                 if not 0.0 <= getattr(cfg, k) <= 1.0]
    if cfg.val_len < cfg.tau_in + cfg.tau_out:
        problems.append("--val-len must be >= tau_in + tau_out")
    if cfg.animate == "peekaboo" and cfg.val_len < 14:
        problems.append("--val-len must be >= 14 for peekaboo (its validation cases look away between steps 6 and T/2)")
    if cfg.buffer and cfg.buffer < cfg.batch + cfg.tau_in + cfg.tau_out:
        problems.append("--buffer must hold at least batch + tau_in + tau_out steps")
    return "; ".join(problems) or None


def parse_config(argv=None, config_cls=Config, presets=PRESETS, description=__doc__):
    """argparse generated from the dataclass; a preset fills what the command line leaves unset."""
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(config_cls):
        flag, meta = "--" + f.name.replace("_", "-"), dict(f.metadata)
        meta["help"] += f" (default: {f.default!r})"
        if f.type in (bool, "bool"):  # --X and --no-X: either, given, wins over a preset
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS, **meta)
        else:
            p.add_argument(flag, type=type(f.default), default=argparse.SUPPRESS, **meta)
    given = vars(p.parse_args(argv))
    try:
        cfg = dataclasses.replace(config_cls(), **preset_values(given.get("preset", ""), presets))
    except ValueError as e:
        p.error(str(e))
    cfg = dataclasses.replace(cfg, **given)
    problem = check(cfg)
    if problem:
        p.error(problem)
    return cfg


def print_summary(summary, out):
    print(f"run folder: {out}")
    for k, v in summary.items():
        print(f"  {k:28s} {v:.4f}")


if __name__ == "__main__":
    cfg = parse_config(sys.argv[1:])
    try:
        summary = train(cfg)
    except FloatingPointError as e:
        raise SystemExit(f"stopped: {e}")
    print_summary(summary, run_dir(cfg))

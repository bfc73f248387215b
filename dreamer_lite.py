"""dreamer_lite: a compact DreamerV3 (Hafner et al. 2023, "Mastering Diverse Domains through World Models").

DreamerV3 is the backbone and the main baseline of the RWM paper (*Embodied Graph: a Relational World
Model*): its world-model losses are the RWM paper's Eq. 2-5 (Section 3.1). The file follows DreamerV3's
method section: symlog and two-hot ("Robust predictions") -> the RSSM ("World model learning"; RWM 3.1)
-> encoders, decoders and heads -> the world-model losses (RWM Eq. 2-5: `kl_losses`, `WorldModel.loss`)
-> the actor-critic in imagination ("Actor critic learning": `lambda_returns`, `ReturnNorm`,
`actor_critic_losses`) -> replay -> the agent (`Agent.update`) -> the training loop (`train`) ->
evaluation -> reporting (plots, RWM Table 1) -> profile tooling -> main.

The core pieces need only numpy/torch and their arguments (no config, no globals), and rwm.py imports
them: symlog/symexp, TwoHot, mlp, RSSM (any embedding in), WorldModel(encoder, decoder, rssm, ...) with
.loss and .imagine, kl_losses, lambda_returns, ReturnNorm, Actor, Critic, actor_critic_losses, ema_update.

Run:  python dreamer_lite.py --env CartPole-v1  (its defaults: imagined continue probabilities, 3x learning rates)
      python dreamer_lite.py --env VoxelMine-v0 --task diamond --steps 40000 --ladder-episodes 200  (a Table 1 row)
      python dreamer_lite.py --env CartPole-v1 --profile 30 --threads 2  (where one update's time goes)
"""

import argparse
import collections
import copy
import csv
import dataclasses
import inspect
import json
import math
import os
import re
import shutil
import time
import warnings
from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from tqdm import tqdm


# -- config ----------------------------------------------------------------------------------------
@dataclass
class Config:
    env: str = "CartPole-v1"  # gymnasium env id with Discrete actions (CartPole-v1, VoxelMine-v0, ...)
    task: str = "stone"  # VoxelMine task (stone, iron, gold, diamond; RWM Table 1); ignored by other envs
    out: str = "runs/dreamer_lite"  # parent folder of the run folder
    name: str = ""  # run folder name under --out (empty: <env>_s<seed>)
    seed: int = 0  # seeds numpy, torch and the envs
    device: str = "auto"  # auto | cpu | cuda
    threads: int = 0  # torch CPU threads for the forward passes (0: torch's default; backward uses one)
    compile: bool = False  # torch.compile the world-model and actor-critic losses (same numbers, faster; minutes to compile cold)
    steps: int = 50_000  # env steps in total (summed over the parallel envs)
    num_envs: int = 1  # parallel envs collecting experience (gymnasium's vector API)
    prefill: int = 1_000  # env steps with uniform random actions that fill the replay before training starts
    train_ratio: float = 256.0  # DreamerV3's train ratio: replayed steps per env step (updates per env step = ratio / (B * T))
    batch_size: int = 16  # B: replayed sequences per world-model update
    seq_len: int = 32  # T: length of each replayed sequence (DreamerV3: 64)
    replay_size: int = 1_000_000  # replay capacity in env steps (per env: replay_size // num_envs)
    deter: int = 64  # size of the RSSM's deterministic state h_t (sized for a 2-core CPU; DreamerV3 XS-S: 256-512)
    groups: int = 8  # the stochastic state z_t: number of categorical variables (DreamerV3: 32)
    classes: int = 8  # the stochastic state z_t: classes per categorical (DreamerV3: 32)
    units: int = 64  # hidden units of every MLP
    layers: int = 2  # hidden layers of every MLP head (encoder, decoder, reward, continue, actor, critic)
    horizon: int = 15  # imagination horizon H of the actor-critic (DreamerV3: 15)
    imag_cont: str = "mode"  # imagined continue flags c_t: mode (DreamerV3, 0/1) or prob (the Bernoulli mean, DreamerV2)
    imag_starts: int = 128  # posterior states of each batch that imagination starts from (0: all B * T, as DreamerV3)
    wm_lr: float = 1e-4  # learning rate of the world model (RWM Eq. 2; DreamerV3: 1e-4)
    actor_lr: float = 3e-5  # learning rate of the actor (DreamerV3: 3e-5)
    critic_lr: float = 3e-5  # learning rate of the critic (DreamerV3: 3e-5)
    log_every: int = 1_000  # env steps between metrics.csv rows
    eval_every: int = 5_000  # env steps between greedy evaluations on held-out seeds (eval_return column; 0: none)
    eval_episodes: int = 5  # episodes per greedy evaluation
    target_return: float = 0.0  # stop once the mean return of the last 20 training episodes reaches this (0: never)
    ladder_episodes: int = 0  # VoxelMine: after training, RWM Table 1 (SR / SL / SVR per task) over this many episodes
    ladder_seed: int = 1_000_000  # first world of the Table 1 episodes (>= 900,000, envs.py's seed discipline)
    ckpt_every: int = 10_000  # env steps between checkpoints for --resume (one is always written at the end)
    resume: bool = False  # continue the run in <out>/<name>/ from its checkpoint
    quiet: bool = False  # no progress bar
    plots: bool = True  # write the return curve and the open-loop prediction plot at the end
    profile: int = 0  # time this many updates phase by phase at these settings, print the table and exit (no run)
    # DreamerV3's fixed hyperparameters (the same in every domain) are the defaults of the pieces below, not
    # flags: 1% unimix, free bits 1 nat and β_pred, β_dyn, β_rep = 1, 0.5, 0.1 (RWM Eq. 2-5), γ = 0.997,
    # λ = 0.95, entropy scale η = 3e-4, slow critic EMA 0.02 and regulariser 1, return-percentile decay 0.99,
    # gradient-norm clips 1000 (world model) and 100 (actor, critic).


# Per-environment defaults, as DreamerV3's configs have them: parse_config applies the env's entry to every
# flag the command line leaves out (Config() itself keeps the generic defaults). Each with its reason.
ENV_DEFAULTS = {
    "CartPole-v1": ({"imag_cont": "prob", "wm_lr": 3e-4, "actor_lr": 1e-4, "critic_lr": 1e-4},
                    "reached 450 within 50k steps on 3/3 seeds in 26-46 minutes; at DreamerV3's learning rates "
                    "ratio 256 plateaued at 200-300 and ratio 1024 took 68-84 minutes; with 0/1 continue "
                    "flags runs plateaued too (docs/EXPERIMENTS.md)"),
    "VoxelMine-v0": ({"train_ratio": 128.0, "eval_every": 10_000, "eval_episodes": 3},
                     "an update costs ~3x a CartPole one (the block-id cube), so ratio 128 keeps 40k env steps "
                     "near 40 minutes on one core; evaluation episodes run to the 3,000-step budget"),
}


def _field_help() -> dict:
    """The one-line comment after each Config field, used as its --help text."""
    try:
        src = inspect.getsource(Config)
    except (OSError, TypeError):  # no source (frozen app): plain help
        return {}
    return {m.group(1): m.group(2) for m in re.finditer(r"^\s+(\w+): \w+ = .*?  # (.*)$", src, re.M)}


def flag(field: str) -> str:
    """The command-line spelling of a Config field: dashes (train_ratio -> train-ratio), as in every script."""
    return field.replace("_", "-")


def parse_config(argv=None) -> Config:
    """Build an argparse parser from the Config dataclass (one flag per field) and parse argv; the
    ENV_DEFAULTS entry of the chosen --env fills every flag the command line does not give."""
    helps = _field_help()
    epilog = "per-environment defaults (used where the flag is not given):\n" + "\n".join(
        f"  {env}: {' '.join(f'--{flag(k)} {v}' for k, v in kv.items())}\n      why: {why}"
        for env, (kv, why) in ENV_DEFAULTS.items())
    p = argparse.ArgumentParser(description=__doc__, epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter,
                                argument_default=argparse.SUPPRESS)  # only the flags given appear in the namespace
    for f in dataclasses.fields(Config):
        kind = {"int": int, "float": float, "str": str, "bool": bool}[getattr(f.type, "__name__", f.type)]
        per_env = "".join(f"; {env}: {kv[f.name]}" for env, (kv, _) in ENV_DEFAULTS.items() if f.name in kv)
        h = f"{helps.get(f.name, '')} (default: {f.default}{per_env})".replace("%", "%%")
        if kind is bool:
            p.add_argument(f"--{flag(f.name)}", action=argparse.BooleanOptionalAction, help=h)
        else:
            p.add_argument(f"--{flag(f.name)}", type=kind, help=h)
    given = vars(p.parse_args(argv))
    env_defaults = ENV_DEFAULTS.get(given.get("env", Config.env), ({}, ""))[0]
    return Config(**{**env_defaults, **given})


def validate(cfg: Config) -> None:
    """Clear errors for impossible configs before any work."""
    if cfg.steps <= 0 or cfg.num_envs <= 0 or cfg.batch_size <= 0 or cfg.seq_len <= 0 or cfg.horizon <= 0:
        raise ValueError("steps, num_envs, batch_size, seq_len and horizon must be positive")
    if cfg.replay_size // cfg.num_envs < cfg.seq_len:
        raise ValueError("replay_size // num_envs must hold at least one sequence of seq_len")
    if cfg.prefill < cfg.seq_len * cfg.num_envs:
        raise ValueError(f"prefill ({cfg.prefill}) must cover one sequence per env (seq_len * num_envs = "
                         f"{cfg.seq_len * cfg.num_envs}) so that the first update has data")
    if cfg.imag_cont not in ("mode", "prob"):
        raise ValueError(f"imag_cont must be mode or prob, got {cfg.imag_cont!r}")
    if cfg.ladder_episodes and not cfg.env.startswith("VoxelMine"):
        raise ValueError(f"ladder_episodes (RWM Table 1) needs a VoxelMine env, got {cfg.env}")
    if cfg.env.startswith("VoxelMine"):
        import envs
        envs.check_eval_worlds(cfg.ladder_seed, "ladder_seed")
    if (min(cfg.train_ratio, cfg.imag_starts, cfg.eval_every, cfg.ladder_episodes, cfg.profile) < 0
            or min(cfg.layers, cfg.eval_episodes) < 1):
        raise ValueError("train_ratio, imag_starts, eval_every, ladder_episodes and profile must be >= 0, "
                         "layers and eval_episodes >= 1")


# -- symlog and two-hot (DreamerV3 "Robust predictions") -------------------------------------------
def symlog(x: torch.Tensor) -> torch.Tensor:
    """DreamerV3: symlog(x) = sign(x) ln(|x| + 1)."""
    return torch.sign(x) * torch.log1p(torch.abs(x))


def symexp(x: torch.Tensor) -> torch.Tensor:
    """DreamerV3: symexp(x) = sign(x) (exp(|x|) - 1), the inverse of symlog."""
    return torch.sign(x) * torch.expm1(torch.abs(x))


class TwoHot:
    """Two-hot encoding of symlog(y) over `num_bins` bins evenly spaced in symlog space on [low, high].

    DreamerV3: the network outputs logits over the bins; the prediction is symexp(softmax(logits) . B)
    and the loss is the cross-entropy against twohot(symlog(y)). Stateless apart from the bin values.
    Copies out with symlog and symexp."""

    def __init__(self, num_bins: int = 255, low: float = -20.0, high: float = 20.0):
        self.bins = torch.linspace(low, high, num_bins)  # (K,) in symlog space

    def encode(self, y: torch.Tensor) -> torch.Tensor:
        """(...) raw targets -> (..., K) weights on the two bins around symlog(y), summing to 1."""
        bins = self.bins.to(y.device)
        x = symlog(y).clamp(bins[0], bins[-1])
        hi = torch.bucketize(x, bins).clamp(1, len(bins) - 1)  # first bin >= x
        lo = hi - 1
        w_hi = (x - bins[lo]) / (bins[hi] - bins[lo])
        out = torch.zeros(*y.shape, len(bins), device=y.device)
        out.scatter_(-1, lo.unsqueeze(-1), (1 - w_hi).unsqueeze(-1))
        out.scatter_add_(-1, hi.unsqueeze(-1), w_hi.unsqueeze(-1))
        return out

    def decode(self, weights: torch.Tensor) -> torch.Tensor:
        """(..., K) probabilities (or two-hot weights) -> (...) raw values symexp(w . B)."""
        return symexp(weights @ self.bins.to(weights.device))

    def mean(self, logits: torch.Tensor) -> torch.Tensor:
        """(..., K) logits -> (...) predicted raw value."""
        return self.decode(logits.softmax(-1))

    def loss(self, logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """(..., K) logits, (...) raw targets -> (...) cross-entropy against twohot(symlog(y))."""
        return -(self.encode(y) * logits.log_softmax(-1)).sum(-1)


# -- RSSM (DreamerV3 "World model learning"; RWM Section 3.1) --------------------------------------
def mlp(inp: int, out: int, units: int, layers: int, zero_out: bool = False) -> nn.Sequential:
    """`layers` x (Linear, LayerNorm, SiLU) then a Linear output (DreamerV3 uses LayerNorm + SiLU).

    zero_out initialises the output layer to zero (DreamerV3 does so for the reward and critic heads,
    so that early predictions are 0 instead of large random values)."""
    mods, d = [], inp
    for _ in range(layers):
        mods += [nn.Linear(d, units), nn.LayerNorm(units), nn.SiLU()]
        d = units
    head = nn.Linear(d, out)
    if zero_out:
        nn.init.zeros_(head.weight)
        nn.init.zeros_(head.bias)
    return nn.Sequential(*mods, head)


def categorical_probs(logits: torch.Tensor, unimix: float) -> torch.Tensor:
    """(..., C) logits -> probabilities mixed with `unimix` uniform (DreamerV3: 1% unimix)."""
    probs = logits.softmax(-1)
    return (1 - unimix) * probs + unimix / logits.shape[-1]


def sample_onehot(probs: torch.Tensor, u: torch.Tensor = None) -> torch.Tensor:
    """(..., C) probabilities -> one-hot sample with straight-through gradients (DreamerV3).
    u: optional (..., 1) uniform draws (the ones this call would make itself, drawn earlier in one call)."""
    u = torch.rand(*probs.shape[:-1], 1, device=probs.device) if u is None else u  # inverse-CDF sampling
    idx = torch.searchsorted(probs.detach().cumsum(-1), u).clamp_(max=probs.shape[-1] - 1)  # (..., 1)
    onehot = torch.zeros_like(probs).scatter_(-1, idx, 1.0)
    if not (torch.is_grad_enabled() and probs.requires_grad):
        return onehot  # no gradient wanted (imagination, acting): the straight-through terms would cancel
    return onehot + probs - probs.detach()  # value: one-hot; gradient: d probs


class RSSM(nn.Module):
    """Recurrent state-space model (DreamerV3 "World model learning"; RWM Section 3.1).

    Sequence model h_t = f(h_{t-1}, z_{t-1}, a_{t-1}) (a GRU), posterior q(z_t | h_t, x_t) from any
    embedding vector of x_t (so rwm.py can feed graph embeddings), prior p(z_t | h_t). z_t is
    `groups` one-hot categoricals of `classes` classes with 1% unimix and straight-through samples.
    The state is a dict {'h': (N, deter), 'z': (N, groups * classes)}; the feature is cat(h, z), (N, F)
    with F = feat_dim = deter + groups * classes. Inputs: embed_dim E of the observation embedding,
    action_dim A of the action vectors. Copies out with mlp, categorical_probs and sample_onehot (above);
    needs only torch."""

    def __init__(self, embed_dim: int, action_dim: int, deter: int = 256, groups: int = 16,
                 classes: int = 16, units: int = 256, unimix: float = 0.01):
        super().__init__()
        self.deter, self.groups, self.classes, self.unimix = deter, groups, classes, unimix
        self.stoch = groups * classes
        self.feat_dim = deter + self.stoch
        self.inp = nn.Sequential(nn.Linear(self.stoch + action_dim, units), nn.LayerNorm(units), nn.SiLU())
        self.gru = nn.GRUCell(units, deter)  # a plain GRU cell; DreamerV3 uses a LayerNorm GRU variant
        self.prior_net = mlp(deter, self.stoch, units, 1)
        self.post_net = mlp(deter + embed_dim, self.stoch, units, 1)

    def initial(self, n: int, device=None) -> dict:
        """Zero state for n sequences (DreamerV3 learns it; zeros is the common simpler choice)."""
        return {"h": torch.zeros(n, self.deter, device=device), "z": torch.zeros(n, self.stoch, device=device)}

    def sample(self, logits: torch.Tensor, u: torch.Tensor = None) -> torch.Tensor:
        """(N, groups * classes) logits -> (N, groups * classes) straight-through one-hot sample.
        u: optional (N, groups, 1) uniform draws (sample_onehot)."""
        probs = categorical_probs(logits.reshape(-1, self.groups, self.classes), self.unimix)
        return sample_onehot(probs, u).reshape(logits.shape)

    def img_step(self, state: dict, action: torch.Tensor) -> tuple:
        """Prior step: (state at t-1, (N, A) a_{t-1}) -> (state at t with z ~ p(z|h), prior logits)."""
        h = self.gru(self.inp(torch.cat([state["z"], action], -1)), state["h"])  # RWM 3.1: h_t = f(h, z, a)
        logits = self.prior_net(h)  # (N, stoch) RWM 3.1: dynamics predictor p(z_t | h_t)
        return {"h": h, "z": self.sample(logits)}, logits

    def observe(self, embed: torch.Tensor, action: torch.Tensor, is_first: torch.Tensor,
                state: dict = None, prior: bool = True) -> tuple:
        """Posterior roll over a sequence.

        embed (B, T, E) embeddings of x_t; action (B, T, A) the action a_{t-1} that led to x_t;
        is_first (B, T) 1 where an episode starts (the state and previous action are reset there).
        Returns (states {'h': (B, T, deter), 'z': (B, T, stoch)}, post logits (B, T, stoch),
        prior logits (B, T, stoch), or None with prior=False, as acting needs no prior).

        The same steps as img_step plus the posterior, with every part that does not depend on the
        recurrence taken out of the time loop (few, larger ops; the same sums up to float rounding):
        the action half of the input layer and the embedding half of the posterior's first layer are
        computed for all T at once, the prior logits after the loop, and the uniform draws of the T
        samples in one call (the same numbers as T calls)."""
        B, T = embed.shape[:2]
        state = state or self.initial(B, embed.device)
        keep = (1.0 - is_first.float()).unsqueeze(-1)  # (B, T, 1) 0 where the state and action are reset
        resets = is_first.bool().any(0).tolist()  # T flags: does any sequence start at t
        inp, post1 = self.inp[0], self.post_net[0]  # Linear(stoch + A, U), Linear(deter + E, U)
        w_z, w_h = inp.weight[:, :self.stoch].t(), post1.weight[:, :self.deter].t()  # (stoch, U), (deter, U)
        a_in = F.linear(action * keep, inp.weight[:, self.stoch:], inp.bias).unbind(1)  # T x (B, U)
        e_post = F.linear(embed, post1.weight[:, self.deter:], post1.bias).unbind(1)  # T x (B, U)
        noise = torch.rand(T, B, self.groups, 1, device=embed.device).unbind(0)  # T x (B, groups, 1)
        inp_norm, inp_act = self.inp[1:]  # LayerNorm, SiLU
        post_norm, post_act, post_out = self.post_net[1:]  # LayerNorm, SiLU, Linear
        h, z, hs, zs, post = state["h"], state["z"], [], [], []
        for t in range(T):  # the one unavoidable time loop
            if resets[t]:
                h, z = h * keep[:, t], z * keep[:, t]
            x = inp_act(inp_norm(torch.addmm(a_in[t], z, w_z)))  # (B, U) SiLU(LN(W [z, a] + b))
            h = self.gru(x, h)  # (B, deter) RWM 3.1: h_t = f(h_{t-1}, z_{t-1}, a_{t-1})
            logits = post_out(post_act(post_norm(torch.addmm(e_post[t], h, w_h))))  # (B, stoch) RWM 3.1: q(z_t | h_t, x_t)
            z = self.sample(logits, noise[t])
            hs.append(h)
            zs.append(z)
            post.append(logits)
        h = torch.stack(hs, 1)  # (B, T, deter)
        return {"h": h, "z": torch.stack(zs, 1)}, torch.stack(post, 1), self.prior_net(h) if prior else None

    def obs_step(self, state: dict, action: torch.Tensor, embed: torch.Tensor, is_first: torch.Tensor) -> dict:
        """One posterior step for acting: (N, ...) inputs as in `observe` without the time axis."""
        states, _, _ = self.observe(embed[:, None], action[:, None], is_first[:, None], state, prior=False)
        return {k: v[:, 0] for k, v in states.items()}

    def imagine(self, start: dict, policy: Callable, horizon: int) -> tuple:
        """Roll the prior `horizon` steps from `start` ({'h': (N, deter), 'z': (N, stoch)}).

        policy(feat (N, F)) -> (N, A) action vector fed to the sequence model (one-hot for a
        Discrete actor; rwm.py may feed a chosen candidate's attributes). Returns features
        (H + 1, N, F) including the start, and actions (H, N, A). Run under torch.no_grad(): the
        actor's gradient comes from re-scoring these actions (REINFORCE), not through the model."""
        state, feats, actions = start, [self.feat(start)], []
        for _ in range(horizon):
            a = policy(feats[-1])
            state, _ = self.img_step(state, a)
            feats.append(self.feat(state))
            actions.append(a)
        return torch.stack(feats), torch.stack(actions)

    @staticmethod
    def feat(state: dict) -> torch.Tensor:
        """(..., deter), (..., stoch) -> (..., F) the model state cat(h, z) that all heads read."""
        return torch.cat([state["h"], state["z"]], -1)


# -- encoders and decoders (DreamerV3: symlog vectors, CNN images; block ids are ours) -------------
def obs_kind(space: gym.Space) -> str:
    """How one observation entry is encoded (our rule; DreamerV3 only has vectors and images):
    'image': uint8 HxWxC Box with C in (1, 3, 4) and high 255; 'ids': Discrete, or an integer Box of
    2+ dims (a grid/cube of category ids such as block types) with at most 1024 ids; 'vector':
    everything else (floats, and 1-D integer counts like position, inventory, health)."""
    if isinstance(space, gym.spaces.Discrete):
        return "ids"
    if not isinstance(space, gym.spaces.Box):
        raise ValueError(f"Unsupported observation space {space}: use Box, Discrete or a Dict of them")
    if space.dtype == np.uint8 and len(space.shape) == 3 and space.shape[-1] in (1, 3, 4) and space.high.max() == 255:
        return "image"
    if np.issubdtype(space.dtype, np.integer) and len(space.shape) >= 2 and id_range(space)[1] <= 1024:
        return "ids"
    return "vector"


def id_range(space: gym.Space) -> tuple:
    """(lowest id, number of ids) of an integer Box or Discrete space."""
    if isinstance(space, gym.spaces.Discrete):
        return int(space.start), int(space.n)
    return int(space.low.min()), int(space.high.max() - space.low.min() + 1)


def space_dict(space: gym.Space) -> dict:
    """The observation space as {key: space}; a non-Dict space becomes {'obs': space}."""
    return dict(space.spaces) if isinstance(space, gym.spaces.Dict) else {"obs": space}


def cnn_layers(shape: tuple) -> int:
    """Number of stride-2 convs that bring an HxW image to at most 4 on its shorter side."""
    h, w = shape[:2]
    n = max(1, int(math.log2(min(h, w) / 4)))
    if h % 2 ** n or w % 2 ** n:
        raise ValueError(f"Image observations need H and W divisible by {2 ** n}, got {shape}")
    return n


class Encoder(nn.Module):
    """Observation dict -> embedding vector, one branch per key (DreamerV3 multi-encoder).

    'vector' keys: symlog then an MLP; 'ids' keys (e.g. VoxelMine's block-id cube): a learned
    embedding per id, flattened, then an MLP; 'image' keys (uint8 HxWxC): a small stride-2 CNN.
    Input: {key: (N, *shape)} tensors from `to_torch`; output (N, embed_dim)."""

    def __init__(self, space: gym.Space, units: int, layers: int, cnn_depth: int = 16, id_embed: int = 8):
        super().__init__()
        self.spaces = space_dict(space)
        self.nets, self.embeds, self.low = nn.ModuleDict(), nn.ModuleDict(), {}
        self.embed_dim = 0
        for key, sp in self.spaces.items():
            kind = obs_kind(sp)
            if kind == "image":
                n, c, d, convs = cnn_layers(sp.shape), sp.shape[-1], cnn_depth, []
                for i in range(n):
                    convs += [nn.Conv2d(c, d * 2 ** i, 4, 2, 1), nn.GroupNorm(1, d * 2 ** i), nn.SiLU()]
                    c = d * 2 ** i
                self.nets[key] = nn.Sequential(*convs, nn.Flatten())
                self.embed_dim += c * (sp.shape[0] // 2 ** n) * (sp.shape[1] // 2 ** n)
            elif kind == "ids":
                self.low[key], num = id_range(sp)
                self.embeds[key] = nn.Embedding(num, id_embed)
                self.nets[key] = mlp(math.prod(sp.shape) * id_embed, units, units, layers - 1)
                self.embed_dim += units
            else:
                self.nets[key] = mlp(math.prod(sp.shape), units, units, layers - 1)
                self.embed_dim += units

    def forward(self, obs: dict) -> torch.Tensor:
        outs = []
        for key, sp in self.spaces.items():
            x = obs[key]
            lead = x.shape[:x.dim() - len(sp.shape)]  # batch dims, e.g. (B, T)
            kind = obs_kind(sp)
            if kind == "image":
                x = x.reshape(-1, *sp.shape).permute(0, 3, 1, 2) / 255.0 - 0.5  # (N, C, H, W)
            elif kind == "ids":  # the embedding lookup as index_select: the same values, and a backward
                # that is one index_add instead of embedding's index sort (the slow part on CPU)
                table = self.embeds[key].weight  # (num_ids, E)
                rows = table.index_select(0, x.reshape(-1) - self.low[key])  # (N * cells, E)
                x = rows.reshape(-1, math.prod(sp.shape) * table.shape[1])  # (N, cells * E)
            else:
                x = symlog(x.reshape(-1, math.prod(sp.shape)))  # DreamerV3: symlog inputs
            outs.append(self.nets[key](x).reshape(*lead, -1))
        return torch.cat(outs, -1)  # (..., embed_dim)


class Decoder(nn.Module):
    """Latent feature (..., F) -> reconstruction loss per observation key, summed (L_pred's decoder
    term; for graphs rwm.py swaps in its own L_graph). 'vector': symlog MSE; 'ids': cross-entropy per
    cell; 'image': MSE on pixels scaled to [-0.5, 0.5] through a transposed CNN."""

    def __init__(self, space: gym.Space, feat_dim: int, units: int, layers: int, cnn_depth: int = 16):
        super().__init__()
        self.spaces = space_dict(space)
        self.nets, self.low, self.num = nn.ModuleDict(), {}, {}
        self.scales = {}  # {key: weight of its loss}, 1 if absent (rwm.py's learned low level weighs its macro)
        for key, sp in self.spaces.items():
            kind = obs_kind(sp)
            if kind == "image":
                n, c = cnn_layers(sp.shape), cnn_depth * 2 ** (cnn_layers(sp.shape) - 1)
                h, w = sp.shape[0] // 2 ** n, sp.shape[1] // 2 ** n
                mods = [nn.Linear(feat_dim, c * h * w), nn.Unflatten(-1, (c, h, w))]
                for i in reversed(range(n)):
                    out = sp.shape[-1] if i == 0 else cnn_depth * 2 ** (i - 1)
                    mods += [nn.ConvTranspose2d(c, out, 4, 2, 1)]
                    if i:
                        mods += [nn.GroupNorm(1, out), nn.SiLU()]
                    c = out
                self.nets[key] = nn.Sequential(*mods)
            elif kind == "ids":
                self.low[key], self.num[key] = id_range(sp)
                self.nets[key] = mlp(feat_dim, math.prod(sp.shape) * self.num[key], units, layers)
            else:
                self.nets[key] = mlp(feat_dim, math.prod(sp.shape), units, layers)

    def predict(self, feat: torch.Tensor) -> dict:
        """(..., F) -> {key: prediction}: vector (..., *shape) raw values, ids (..., *shape) argmax ids,
        image (..., H, W, C) in [0, 255]."""
        out, lead = {}, feat.shape[:-1]
        for key, sp in self.spaces.items():
            y, kind = self.nets[key](feat.reshape(-1, feat.shape[-1])), obs_kind(sp)
            if kind == "image":
                out[key] = ((y.permute(0, 2, 3, 1) + 0.5) * 255).clamp(0, 255).reshape(*lead, *sp.shape)
            elif kind == "ids":
                out[key] = y.reshape(*lead, *sp.shape, self.num[key]).argmax(-1) + self.low[key]
            else:
                out[key] = symexp(y).reshape(*lead, *sp.shape)
        return out

    def loss(self, feat: torch.Tensor, obs: dict) -> torch.Tensor:
        """(B, T, F) features, {key: (B, T, *shape)} targets -> (B, T) reconstruction loss."""
        total, lead = 0.0, feat.shape[:-1]
        for key, sp in self.spaces.items():
            y, kind = self.nets[key](feat.reshape(-1, feat.shape[-1])), obs_kind(sp)
            x = obs[key].reshape(-1, *sp.shape)
            if kind == "image":
                target = x.permute(0, 3, 1, 2) / 255.0 - 0.5
                loss = ((y - target) ** 2).flatten(1).sum(-1)  # (N,)
            elif kind == "ids":
                logits = y.reshape(-1, self.num[key])  # (N * cells, num_ids)
                ce = F.cross_entropy(logits, (x - self.low[key]).reshape(-1), reduction="none")
                loss = ce.reshape(x.shape[0], -1).sum(-1)
            else:  # DreamerV3: symlog squared error
                loss = ((y - symlog(x.reshape(x.shape[0], -1))) ** 2).sum(-1)
            total = total + (loss * self.scales[key] if key in self.scales else loss).reshape(lead)
        return total


# -- world model: reward and continue heads, losses (RWM Eq. 2-5) ----------------------------------
def kl_losses(post_logits: torch.Tensor, prior_logits: torch.Tensor, groups: int, unimix: float = 0.01,
              free_nats: float = 1.0) -> tuple:
    """KL balancing with free bits: (..., stoch) posterior and prior logits -> (L_dyn, L_rep), each (...).

    Both losses have the value KL[q || p]; they differ only in where the gradient stops, so the two
    distributions and their logs are computed once and each loss detaches its own half. Below `free_nats`
    each loss is the constant free_nats with zero gradient. Copies out with categorical_probs."""
    shape = (*post_logits.shape[:-1], groups, -1)
    q = categorical_probs(post_logits.reshape(shape), unimix)  # (..., groups, classes) posterior
    p = categorical_probs(prior_logits.reshape(shape), unimix)  # prior
    log_q, log_p = q.log(), p.log()
    kl_dyn = (q.detach() * (log_q.detach() - log_p)).sum((-2, -1))  # KL[sg(q) || p]
    kl_rep = (q * (log_q - log_p.detach())).sum((-2, -1))  # KL[q || sg(p)]
    l_dyn = torch.clamp(kl_dyn, min=free_nats)  # RWM Eq. 4: L_dyn = max(1, KL[sg(q) || p])
    l_rep = torch.clamp(kl_rep, min=free_nats)  # RWM Eq. 5: L_rep = max(1, KL[q || sg(p)])
    return l_dyn, l_rep


class WorldModel(nn.Module):
    """Encoder + RSSM + heads: decoder, two-hot reward, Bernoulli continue (RWM Eq. 2-5).

    encoder: any module {key: (B, T, ...)} -> (B, T, E) with an `embed_dim` attribute; decoder: any
    module with `loss(feat (B, T, F), obs) -> (B, T)` (rwm.py passes a graph encoder and a graph-metrics
    decoder here). `WorldModel.for_space` builds the observation-space ones of this file."""

    def __init__(self, encoder: nn.Module, decoder: nn.Module, rssm: "RSSM", units: int, layers: int):
        super().__init__()
        self.encoder, self.decoder, self.rssm = encoder, decoder, rssm
        feat = rssm.feat_dim
        self.reward = mlp(feat, 255, units, layers, zero_out=True)  # two-hot logits of r_t
        self.cont = mlp(feat, 1, units, layers)  # Bernoulli logit of c_t = 1 - terminal_t
        self.twohot = TwoHot()

    @classmethod
    def for_space(cls, obs_space: gym.Space, action_dim: int, cfg: Config) -> "WorldModel":
        """Encoder/decoder for a Box, image or Dict observation space, sized by cfg."""
        encoder = Encoder(obs_space, cfg.units, cfg.layers)
        rssm = RSSM(encoder.embed_dim, action_dim, cfg.deter, cfg.groups, cfg.classes, cfg.units)
        decoder = Decoder(obs_space, rssm.feat_dim, cfg.units, cfg.layers)
        return cls(encoder, decoder, rssm, cfg.units, cfg.layers)

    def loss(self, batch: dict, free_nats: float = 1.0, betas: tuple = (1.0, 0.5, 0.1)) -> tuple:
        """One replay batch {obs: {key: (B, T, ...)}, action (B, T, A) previous actions, reward (B, T),
        is_first (B, T), is_terminal (B, T)} -> (scalar loss, {name: detached scalar tensor}, posterior
        states (B, T, ...)). free_nats: the free bits of Eq. 4-5; betas: (β_pred, β_dyn, β_rep) of Eq. 2,
        DreamerV3's values by default. The stats stay tensors (no .item()), so a torch.compile'd loss is
        one graph."""
        embed = self.encoder(batch["obs"])  # (B, T, E)
        states, post, prior = self.rssm.observe(embed, batch["action"], batch["is_first"])
        feat = self.rssm.feat(states)  # (B, T, F)
        l_dec = self.decoder.loss(feat, batch["obs"])  # (B, T)
        l_rew = self.twohot.loss(self.reward(feat), batch["reward"])  # (B, T)
        l_con = F.binary_cross_entropy_with_logits(self.cont(feat)[..., 0], 1.0 - batch["is_terminal"],
                                                   reduction="none")  # (B, T)
        l_dyn, l_rep = kl_losses(post, prior, self.rssm.groups, self.rssm.unimix, free_nats)  # RWM Eq. 4, 5
        l_pred = l_dec + l_rew + l_con  # RWM Eq. 3: L_pred = L_obs + L_rew + L_con (L_graph in RWM)
        b_pred, b_dyn, b_rep = betas
        loss = (b_pred * l_pred + b_dyn * l_dyn + b_rep * l_rep).mean()  # RWM Eq. 2, mean over (B, T)
        parts = {"wm": loss, "dec": l_dec.mean(), "rew": l_rew.mean(), "con": l_con.mean(),
                 "dyn": l_dyn.mean(), "rep": l_rep.mean()}
        return loss, {k: v.detach() for k, v in parts.items()}, {k: v.detach() for k, v in states.items()}

    @torch.no_grad()
    def imagine(self, start: dict, policy: Callable, horizon: int, cont_mode: bool = True) -> tuple:
        """Imagined trajectories from start states ({'h': (N, deter), 'z': (N, stoch)}, e.g. every
        posterior state of a batch) -> feat (H + 1, N, F), action (H, N, A), reward (H, N) r_1..r_H,
        cont (H, N) c_1..c_H: the continue head's mode, 0/1 (DreamerV3), or with cont_mode=False its
        probability (DreamerV2), which keeps a signal from states that end with probability < 0.5."""
        feat, action = self.rssm.imagine(start, policy, horizon)
        reward = self.twohot.mean(self.reward(feat[1:]))
        logit = self.cont(feat[1:])[..., 0]
        cont = (logit > 0).float() if cont_mode else torch.sigmoid(logit)
        return feat, action, reward, cont


# -- actor-critic in imagination (DreamerV3 "Actor critic learning") -------------------------------
def lambda_returns(reward: torch.Tensor, cont: torch.Tensor, value: torch.Tensor, gamma: float,
                   lam: float) -> torch.Tensor:
    """λ-returns R_0..R_{H-1}: reward (H, N) r_1..r_H, cont (H, N) c_1..c_H, value (H + 1, N) v_0..v_H.

    DreamerV3: R_t = r_{t+1} + γ c_{t+1} ((1 - λ) v_{t+1} + λ R_{t+1}), bootstrapped with R_H = v_H."""
    out, ret = [], value[-1]
    for t in reversed(range(reward.shape[0])):
        ret = reward[t] + gamma * cont[t] * ((1 - lam) * value[t + 1] + lam * ret)
        out.append(ret)
    return torch.stack(out[::-1])  # (H, N)


class ReturnNorm(nn.Module):
    """DreamerV3 return normalisation: S = EMA of (P95 - P5) of the λ-returns; advantages / max(1, S).

    The two percentiles are tracked by separate EMAs (as DreamerV3's code does); buffers so they are
    saved with the state dict."""

    def __init__(self, decay: float = 0.99):
        super().__init__()
        self.decay = decay
        self.register_buffer("low", torch.zeros(()))
        self.register_buffer("high", torch.zeros(()))

    def update(self, returns: torch.Tensor) -> None:
        """Fold one batch of returns (any shape) into the percentile EMAs."""
        q = torch.quantile(returns.detach().flatten().float(), torch.tensor([0.05, 0.95], device=returns.device))
        self.low.mul_(self.decay).add_((1 - self.decay) * q[0])
        self.high.mul_(self.decay).add_((1 - self.decay) * q[1])

    def scale(self) -> torch.Tensor:
        """max(1, P95 - P5): returns are divided by it, so small returns are not blown up."""
        return torch.clamp(self.high - self.low, min=1.0)


class Actor(nn.Module):
    """Discrete policy π(a | s): MLP logits with 1% unimix. rwm.py can replace it by any module whose
    policy gives (N, A) action vectors and whose log-probs/entropies it computes itself."""

    def __init__(self, feat_dim: int, num_actions: int, units: int, layers: int, unimix: float = 0.01):
        super().__init__()
        self.net, self.unimix, self.num_actions = mlp(feat_dim, num_actions, units, layers), unimix, num_actions

    def probs(self, feat: torch.Tensor) -> torch.Tensor:
        """(..., F) -> (..., A) action probabilities."""
        return categorical_probs(self.net(feat), self.unimix)

    def sample(self, feat: torch.Tensor) -> torch.Tensor:
        """(N, F) -> (N, A) one-hot actions."""
        return sample_onehot(self.probs(feat)).detach()

    def logp_entropy(self, feat: torch.Tensor, action: torch.Tensor) -> tuple:
        """(..., F), one-hot (..., A) -> (log π(a|s), H[π(.|s)]), each (...)."""
        logp = self.probs(feat).log()
        return (logp * action).sum(-1), -(logp.exp() * logp).sum(-1)


class Critic(nn.Module):
    """v(s) as two-hot logits over symlog bins (DreamerV3), zero-initialised output."""

    def __init__(self, feat_dim: int, units: int, layers: int):
        super().__init__()
        self.net, self.twohot = mlp(feat_dim, 255, units, layers, zero_out=True), TwoHot()

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        """(..., F) -> (..., 255) logits."""
        return self.net(feat)

    def value(self, feat: torch.Tensor) -> torch.Tensor:
        """(..., F) -> (...) predicted return."""
        return self.twohot.mean(self.net(feat))


def actor_critic_losses(feat: torch.Tensor, logp: torch.Tensor, entropy: torch.Tensor, reward: torch.Tensor,
                        cont: torch.Tensor, critic: Critic, slow_critic: Critic, retnorm: ReturnNorm,
                        gamma: float = 0.997, lam: float = 0.95, eta: float = 3e-4,
                        slow_reg: float = 1.0, start_cont: torch.Tensor = None) -> tuple:
    """DreamerV3 actor and critic losses on one imagined batch (no model gradients needed).

    feat (H + 1, N, F) imagined features s_0..s_H; logp, entropy (H, N) log π(a_t|s_t) and H[π(.|s_t)]
    with gradients into the actor; reward, cont (H, N) predicted r_1..r_H and c_1..c_H; start_cont (N,)
    c_0 = 1 - is_terminal of each start state (None: all 1); critic, slow_critic: Critic; retnorm:
    ReturnNorm, updated in place. Defaults: DreamerV3's γ, λ, entropy scale η and slow-critic weight.
    Returns (actor loss, critic loss, {name: detached scalar tensor}). Copies out with lambda_returns,
    ReturnNorm, Critic and TwoHot; needs only torch."""
    feat = feat.detach()
    logits = critic(feat)  # (H + 1, N, K), one forward serves the targets and the loss
    tw = critic.twohot
    with torch.no_grad():
        value = tw.mean(logits.detach())  # (H + 1, N) v_0..v_H (DreamerV3 v1 bootstraps from the fast critic)
        ret = lambda_returns(reward, cont, value, gamma, lam)  # (H, N)
        # Trajectory weight: probability of still being alive, w_0 = c_0, w_t = c_0 prod_{1<=k<=t} γ c_k.
        # DreamerV3 sets c_0 = 1 - is_terminal of the replayed start state (its weight is
        # cumprod(γ c) / γ over c_0..c_H), so trajectories imagined from a terminal state count zero.
        c0 = torch.ones_like(cont[:1]) if start_cont is None else start_cont[None].to(cont.dtype)  # (1, N)
        weight = torch.cat([c0, c0 * torch.cumprod(gamma * cont, 0)[:-1]], 0)  # (H, N)
        retnorm.update(ret)
        adv = (ret - value[:-1]) / retnorm.scale()  # DreamerV3: (R - v) / max(1, S)
        slow_target = slow_critic.value(feat[:-1])  # (H, N)
    # DreamerV3 actor: REINFORCE for discrete actions plus entropy bonus η H[π].
    actor_loss = -(weight * (logp * adv + eta * entropy)).mean()
    # DreamerV3 critic: two-hot CE to the λ-return, plus a regulariser towards the slow (EMA) critic.
    # Both terms are cross-entropies of the same logits, so one log-softmax serves them: -(y_ret + slow_reg
    # y_slow) . log softmax(logits), the sum of the two TwoHot.loss values up to float rounding.
    target = tw.encode(ret) + slow_reg * tw.encode(slow_target)  # (H, N, K)
    critic_loss = (weight * -(target * logits[:-1].log_softmax(-1)).sum(-1)).mean()
    stats = {"actor": actor_loss.detach(), "critic": critic_loss.detach(), "entropy": entropy.detach().mean(),
             "ret": ret.mean(), "ret_scale": retnorm.scale()}
    return actor_loss, critic_loss, stats


@torch.no_grad()
def ema_update(slow: nn.Module, fast: nn.Module, rate: float = 0.02) -> None:
    """slow <- (1 - rate) slow + rate fast (DreamerV3 slow critic, rate 0.02 every update)."""
    torch._foreach_lerp_(list(slow.parameters()), list(fast.parameters()), rate)  # one call for all tensors


# -- replay (DreamerV3: uniform replay of sequences) -----------------------------------------------
class Replay:
    """Uniform replay of fixed-length sequences, one ring buffer column per parallel env.

    Row t of a column holds (obs_t, a_{t-1}, r_t, is_first_t, is_terminal_t): the action that led to
    obs_t and the reward received on arriving there, DreamerV3's layout. Sequences may cross episode
    boundaries; is_first resets the RSSM there."""

    def __init__(self, capacity: int, num_envs: int, rng: np.random.Generator):
        self.capacity, self.num_envs, self.rng = capacity, num_envs, rng
        self.data, self.ptr, self.size = None, 0, 0

    def add(self, row: dict) -> None:
        """row: flat {name: (num_envs, ...) array} ('obs/<key>' for observation entries)."""
        if self.data is None:
            self.data = {k: np.zeros((self.capacity, *v.shape), v.dtype) for k, v in row.items()}
        for k, v in row.items():
            self.data[k][self.ptr] = v
        self.ptr, self.size = (self.ptr + 1) % self.capacity, min(self.size + 1, self.capacity)

    def sample(self, batch: int, length: int) -> dict:
        """-> {name: (batch, length, ...)} sequences with start positions and envs drawn uniformly."""
        if self.size < length:
            raise ValueError(f"Replay holds {self.size} steps per env, fewer than seq_len={length}")
        oldest = self.ptr if self.size == self.capacity else 0
        start = oldest + self.rng.integers(0, self.size - length + 1, batch)  # (batch,)
        rows = (start[:, None] + np.arange(length)) % self.capacity  # (batch, length)
        envs = self.rng.integers(0, self.num_envs, batch)[:, None]  # (batch, 1)
        return {k: v[rows, envs] for k, v in self.data.items()}

    def state_dict(self) -> dict:
        return {"ptr": self.ptr, "size": self.size, "data": None if self.data is None else
                {k: v[:self.size] if self.size < self.capacity else v for k, v in self.data.items()}}

    def load_state_dict(self, s: dict) -> None:
        self.ptr, self.size = s["ptr"], s["size"]
        if s["data"] is not None:
            self.data = {k: np.zeros((self.capacity, *v.shape[1:]), v.dtype) for k, v in s["data"].items()}
            for k, v in s["data"].items():
                self.data[k][:len(v)] = v


def make_row(obs, prev_action: np.ndarray, reward: np.ndarray, is_first: np.ndarray, is_terminal: np.ndarray,
             num_actions: int) -> dict:
    """One replay row for N envs: obs (array or dict of arrays, leading N axis), prev_action (N,) ints
    a_{t-1}, reward (N,) r_t, is_first (N,) bools, is_terminal (N,) bools -> {'obs/<key>': (N, ...),
    'action': (N, A) one-hot (zero where is_first), 'reward', 'is_first', 'is_terminal': (N,) float32}."""
    keep = ~np.asarray(is_first, bool)
    row = {f"obs/{k}": np.asarray(v) for k, v in (obs.items() if isinstance(obs, dict) else [("obs", obs)])}
    row["action"] = np.eye(num_actions, dtype=np.float32)[np.asarray(prev_action)] * keep[:, None]
    row["reward"] = (np.asarray(reward) * keep).astype(np.float32)
    row["is_first"] = (~keep).astype(np.float32)
    row["is_terminal"] = np.asarray(is_terminal, np.float32)
    return row


def to_torch(rows: dict, obs_space: gym.Space, device) -> dict:
    """Replay/env arrays -> the tensors the model reads: {'obs': {key: tensor}, 'action', ...}.

    Integer observations stay integer (long) for the embedding, images stay 0..255 floats."""
    out = {"obs": {}}
    for k, v in rows.items():
        t = torch.as_tensor(v, device=device)
        if k.startswith("obs/"):
            kind = obs_kind(space_dict(obs_space)[k[4:]])
            out["obs"][k[4:]] = t.long() if kind == "ids" else t.float()
        else:
            out[k] = t.float()
    return out


# -- the agent: world model + actor-critic, and one update -----------------------------------------
WM_CLIP, AC_CLIP = 1000.0, 100.0  # DreamerV3: gradient-norm clips of the world model, of the actor and the critic


class Agent:
    """World model + actor + critic + slow critic + optimisers, and the update that trains them."""

    def __init__(self, obs_space: gym.Space, num_actions: int, cfg: Config, device):
        self.cfg, self.device, self.obs_space, self.num_actions = cfg, device, obs_space, num_actions
        self.wm = WorldModel.for_space(obs_space, num_actions, cfg).to(device)
        feat = self.wm.rssm.feat_dim
        self.actor = Actor(feat, num_actions, cfg.units, cfg.layers).to(device)
        self.critic = Critic(feat, cfg.units, cfg.layers).to(device)
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.retnorm = ReturnNorm().to(device)
        # DreamerV3 optimiser settings: Adam, eps 1e-8 (model) / 1e-5 (actor, critic). fused: one kernel for
        # the whole step (the same update up to float rounding, ~3x cheaper than a per-op step here).
        self.opt_wm = torch.optim.Adam(self.wm.parameters(), cfg.wm_lr, eps=1e-8, fused=True)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), cfg.actor_lr, eps=1e-5, fused=True)
        self.opt_critic = torch.optim.Adam(self.critic.parameters(), cfg.critic_lr, eps=1e-5, fused=True)
        self.wm_loss, self.ac_losses, self.compiled = self.wm.loss, self.imagined_losses, False
        if cfg.compile and compile_problem() is None:
            self.wm_loss = torch.compile(self.wm.loss, options=COMPILE_OPTIONS)
            self.ac_losses = torch.compile(self.imagined_losses, options=COMPILE_OPTIONS)
            self.compiled = True
        elif cfg.compile:
            self.eager_fallback(compile_problem())

    @torch.no_grad()
    def act(self, state: dict, obs: dict, prev_action: torch.Tensor, is_first: torch.Tensor,
            random: bool = False, greedy: bool = False) -> tuple:
        """One acting step for N envs: posterior update with x_t, then a_t ~ π (greedy: the mode of π).
        -> (state, (N, A) one-hot)."""
        state = self.wm.rssm.obs_step(state, prev_action, self.wm.encoder(obs), is_first)
        if random:  # prefill: uniform random actions (drawn from torch's generator, so seeded)
            idx = torch.randint(self.num_actions, (prev_action.shape[0],), device=self.device)
            return state, F.one_hot(idx, self.num_actions).float()
        feat = self.wm.rssm.feat(state)
        if greedy:
            return state, F.one_hot(self.actor.probs(feat).argmax(-1), self.num_actions).float()
        return state, self.actor.sample(feat)

    def update(self, batch: dict) -> dict:
        """One world-model update, then one actor-critic update in imagination from every posterior
        state of the batch (DreamerV3 trains both on each replay batch). -> {loss name: float}."""
        stats, states = self.guarded(lambda: self.update_world_model(batch))
        start = {k: v.reshape(-1, v.shape[-1]) for k, v in states.items()}  # (B * T, ...) start states
        start_cont = 1.0 - batch["is_terminal"].reshape(-1)  # (B * T,) c_0 of each start
        if self.cfg.imag_starts:  # our CPU saving: a random subset of the starts (DreamerV3 uses all)
            keep = torch.randperm(len(start["h"]), device=self.device)[:self.cfg.imag_starts]
            start, start_cont = {k: v[keep] for k, v in start.items()}, start_cont[keep]
        stats.update(self.guarded(lambda: self.update_actor_critic(start, start_cont)))
        return {k: float(v) for k, v in stats.items()}

    def update_world_model(self, batch: dict) -> tuple:
        """One gradient step on RWM Eq. 2. -> ({name: scalar tensor}, detached posterior states (B, T, ...))."""
        loss, stats, states = self.wm_loss(batch)  # DreamerV3's free bits and β (WorldModel.loss's defaults)
        check_finite(loss, "world model")
        self.opt_wm.zero_grad(set_to_none=True)
        backward_one_thread(loss)
        nn.utils.clip_grad_norm_(self.wm.parameters(), WM_CLIP, foreach=True)
        self.opt_wm.step()
        return stats, states

    def update_actor_critic(self, start: dict, start_cont: torch.Tensor) -> dict:
        """Imagine H steps from `start` with the actor (`imagined_losses`), then one actor and one critic
        step and the slow critic's EMA. start_cont (N,): 1 - is_terminal of each start. -> {name: scalar tensor}."""
        actor_loss, critic_loss, stats = self.ac_losses(start, start_cont)
        check_finite(actor_loss, "actor")
        check_finite(critic_loss, "critic")
        for opt in (self.opt_actor, self.opt_critic):
            opt.zero_grad(set_to_none=True)
        backward_one_thread(actor_loss + critic_loss)  # disjoint parameters: each gets its own loss's gradient
        for opt, net in ((self.opt_actor, self.actor), (self.opt_critic, self.critic)):
            nn.utils.clip_grad_norm_(net.parameters(), AC_CLIP, foreach=True)
            opt.step()
        ema_update(self.slow_critic, self.critic)
        return stats

    def imagined_losses(self, start: dict, start_cont: torch.Tensor) -> tuple:
        """The forward half of `update_actor_critic`: imagination from `start` ({'h': (N, deter), 'z': (N, stoch)}),
        then the actor and critic losses (DreamerV3's γ, λ, η and slow-critic weight: actor_critic_losses's
        defaults). -> (actor loss, critic loss, {name: scalar tensor})."""
        feat, action, reward, cont = self.wm.imagine(start, self.actor.sample, self.cfg.horizon,
                                                     self.cfg.imag_cont == "mode")  # (H + 1, N, F), (H, N, A), (H, N), (H, N)
        logp, entropy = self.actor.logp_entropy(feat[:-1], action)  # (H, N) with actor gradients
        return actor_critic_losses(feat, logp, entropy, reward, cont, self.critic, self.slow_critic, self.retnorm,
                                   start_cont=start_cont)

    def modules(self) -> dict:
        return {"wm": self.wm, "actor": self.actor, "critic": self.critic, "slow_critic": self.slow_critic,
                "retnorm": self.retnorm, "opt_wm": self.opt_wm, "opt_actor": self.opt_actor,
                "opt_critic": self.opt_critic}

    def eager_fallback(self, why: str) -> None:
        """Give up on --compile: warn once and use the eager losses from now on (the same numbers)."""
        warnings.warn(f"--compile: {why}; running the eager update instead (same numbers, slower)", stacklevel=2)
        self.wm_loss, self.ac_losses, self.compiled = self.wm.loss, self.imagined_losses, False

    def guarded(self, phase: Callable) -> dict:
        """Run one update phase; if the compiled code fails (its compile happens in the first forward and
        backward), restore torch's RNG, warn and redo the phase eagerly. Parameters change only after the
        backward, so the redone phase computes what an eager run would have."""
        rng = torch.get_rng_state()
        try:
            return phase()
        except FloatingPointError:  # a NaN loss is the run's problem, not the compiler's
            raise
        except Exception as e:  # noqa: BLE001  inductor raises many kinds (BackendCompilerFailed, ...)
            if not self.compiled:  # an eager exception is a real error, not the compiler's
                raise
            torch.set_rng_state(rng)
            self.eager_fallback(f"compiling failed ({type(e).__name__}: {str(e).splitlines()[0][:200]})")
            return phase()


def check_finite(loss: torch.Tensor, name: str) -> None:
    """Raise FloatingPointError naming the loss; the training loop adds the step and keeps the checkpoint."""
    if not torch.isfinite(loss):
        raise FloatingPointError(f"{name} loss is {loss.item()}")


def backward_one_thread(loss: torch.Tensor) -> None:
    """loss.backward() on one torch thread, whatever --threads is. The forward ops give the same bits on
    1 or 2 threads (tested at the CartPole sizes), but LayerNorm's weight/bias gradients are summed per
    thread; on one thread a seed's numbers do not depend on --threads, and the forward still gets the
    extra threads (its large heads and softmaxes are most of what parallelises)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        loss.backward()
    finally:
        torch.set_num_threads(n)


# --compile: each loss's forward and backward become fused C++ kernels; fallback_random keeps eager's
# random stream, so the compiled update computes the eager numbers up to float rounding; cpp_wrapper
# calls the kernels from C++ instead of Python (the same numbers, fewer Python calls); build_separate
# compiles that wrapper at -O1 apart from the -O3 kernels (the same numbers, a shorter cold compile).
COMPILE_OPTIONS = {"fallback_random": True, "cpp_wrapper": True, "cpp_wrapper_build_separate": True}


def compile_problem() -> str:
    """Why --compile cannot run here (no C++ compiler, an inductor option this torch lacks), or None."""
    if not any(shutil.which(c) for c in ("g++", "clang++", "c++")):
        return "no C++ compiler (g++ or clang++) for inductor's CPU kernels"
    import torch._inductor.config as inductor_config
    missing = [k for k in COMPILE_OPTIONS if not hasattr(inductor_config, k)]
    return f"this torch's inductor has no option {missing[0]!r}" if missing else None


# -- training loop (DreamerV3: act, replay, train at the train ratio) ------------------------------
def train(cfg: Config) -> dict:
    """DreamerV3's loop: act in the envs with the actor, store every step in the replay and, once it is
    prefilled, do train_ratio / (B * T) updates per env step, each a world-model step (RWM Eq. 2-5) and
    an actor-critic step in imagination. Writes <out>/<name>/ (config.json, metrics.csv,
    checkpoint.pt, plots) and returns a summary dict. rwm.py builds its own loop from the pieces above."""
    validate(cfg)
    run_dir, device = start_run(cfg)
    ckpt = os.path.join(run_dir, "checkpoint.pt")
    rng = np.random.default_rng(cfg.seed)
    envs = make_vector_env(cfg)
    agent = Agent(envs.single_observation_space, envs.single_action_space.n, cfg, device)
    replay = Replay(max(cfg.replay_size // cfg.num_envs, cfg.seq_len), cfg.num_envs, rng)
    prog = resume_or_begin(cfg, run_dir, agent, replay, rng)
    E, A, ratio = cfg.num_envs, agent.num_actions, cfg.train_ratio / (cfg.batch_size * cfg.seq_len)
    obs, _ = envs.reset(seed=train_seeds(cfg, prog.step))  # env state is not checkpointed: fresh episodes
    row = make_row(obs, np.zeros(E, int), np.zeros(E), np.ones(E, bool), np.zeros(E, bool), A)
    state, done = agent.wm.rssm.initial(E, device), np.zeros(E, bool)
    log, last_ckpt = RunLog(cfg, run_dir, prog), prog.step
    try:
        while prog.step < cfg.steps:
            # store (x_t, a_{t-1}, r_t); z_t ~ q(z_t | h_t, x_t); a_t ~ π(a_t | h_t, z_t) (uniform while prefilling)
            replay.add(row)
            x = to_torch(row, agent.obs_space, device)
            state, action = agent.act(state, x["obs"], x["action"], x["is_first"], random=prog.step < cfg.prefill)
            a = action.argmax(-1).cpu().numpy()
            obs, reward, term, trunc, _ = envs.step(a)
            row = make_row(obs, a, reward, done, term, A)  # NEXT_STEP autoreset: after a done step comes a reset obs
            log.env_step(prog, reward, first=done, done=term | trunc)
            done, prog.step = term | trunc, prog.step + E
            if prog.step >= cfg.prefill:  # train ratio: `ratio` updates per env step, carried over as credit
                prog.credit += E * ratio
                while prog.credit >= 1.0:  # world model (RWM Eq. 2-5), then the actor-critic in imagination
                    batch = to_torch(replay.sample(cfg.batch_size, cfg.seq_len), agent.obs_space, device)
                    log.losses.append(agent.update(batch))
                    prog.updates, prog.credit = prog.updates + 1, prog.credit - 1.0
            if cfg.eval_every and prog.step // cfg.eval_every > (prog.step - E) // cfg.eval_every:
                log.eval_return = evaluate(agent, cfg, cfg.eval_episodes)
            log.maybe_write(prog)
            if prog.step - last_ckpt >= cfg.ckpt_every:
                save_run(ckpt, cfg, agent, replay, rng, prog, log.elapsed())
                last_ckpt = prog.step
            if cfg.target_return and len(prog.recent) == 20 and np.mean(prog.recent) >= cfg.target_return:
                if log.last_log != prog.step:  # the stopping step gets one row, not a second empty one
                    log.write(prog)
                break
    except FloatingPointError as e:  # keep the last good checkpoint, name the step
        raise FloatingPointError(f"NaN/inf at env step {prog.step}, update {prog.updates}: {e}; "
                                 f"last good checkpoint kept at {ckpt}") from None
    finally:
        log.close()
        envs.close()
    save_run(ckpt, cfg, agent, replay, rng, prog, log.elapsed())
    return finish_run(cfg, run_dir, agent, prog, log)


@dataclass
class Progress:
    """Where a run stands: checkpointed, so that --resume continues from it."""
    step: int = 0  # env steps so far (summed over the envs)
    updates: int = 0  # updates so far
    credit: float = 0.0  # updates earned by the train ratio and not yet done
    episodes: int = 0  # training episodes ended so far
    wall: float = 0.0  # seconds the run has trained (before this process, when resumed)
    recent: list = dataclasses.field(default_factory=list)  # returns of the last 20 training episodes


def start_run(cfg: Config) -> tuple:
    """The run folder, torch threads and device, and the seeds of numpy and torch. -> (run_dir, device)."""
    run_dir = os.path.join(cfg.out, cfg.name or f"{cfg.env}_s{cfg.seed}")
    os.makedirs(run_dir, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = pick_device(cfg.device)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    return run_dir, device


def resume_or_begin(cfg: Config, run_dir: str, agent: "Agent", replay: Replay, rng: np.random.Generator) -> Progress:
    """--resume: restore the checkpoint in place and drop the metrics rows logged after it; else a new
    metrics.csv. Writes config.json either way."""
    csv_path = os.path.join(run_dir, "metrics.csv")
    if cfg.resume:
        prog = load_checkpoint(os.path.join(run_dir, "checkpoint.pt"), agent, replay, rng)
        keep_csv_rows(csv_path, prog.step)
    else:
        prog = Progress()
        with open(csv_path, "w", newline="") as f:
            csv.writer(f).writerow(METRIC_FIELDS)
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump(dataclasses.asdict(cfg), f, indent=2)
    return prog


def save_run(path: str, cfg: Config, agent: "Agent", replay: Replay, rng: np.random.Generator, prog: Progress,
             wall: float) -> None:
    """checkpoint.pt: every module and optimiser, the replay, both RNGs and the progress counters."""
    save_checkpoint(path, {**{k: m.state_dict() for k, m in agent.modules().items()},
                           "replay": replay.state_dict(), "np_rng": rng.bit_generator.state,
                           "torch_rng": torch.get_rng_state(), **dataclasses.asdict(prog), "wall": wall,
                           "config": dataclasses.asdict(cfg)})


def load_checkpoint(path: str, agent: "Agent", replay: Replay, rng: np.random.Generator) -> Progress:
    """Restore modules, optimisers, replay and RNGs in place. -> the run's Progress."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"--resume: no checkpoint at {path}")
    ck = torch.load(path, map_location="cpu", weights_only=False)  # load_state_dict moves tensors to the device
    for k, m in agent.modules().items():
        m.load_state_dict(ck[k])
    replay.load_state_dict(ck["replay"])
    rng.bit_generator.state = ck["np_rng"]
    torch.set_rng_state(ck["torch_rng"])
    return Progress(**{f.name: ck[f.name] for f in dataclasses.fields(Progress)})


def finish_run(cfg: Config, run_dir: str, agent: "Agent", prog: Progress, log: "RunLog") -> dict:
    """After the last checkpoint: the plots, the summary and, with --ladder-episodes, RWM Table 1."""
    wall = log.elapsed()
    if cfg.plots:
        plot_returns(log.path, os.path.join(run_dir, "returns.png"), cfg.env)
        plot_open_loop(agent, cfg, os.path.join(run_dir, "open_loop.png"))
    summary = {"run_dir": run_dir, "env_steps": prog.step, "updates": prog.updates, "episodes": prog.episodes,
               "last_return": log.last_return,
               "return_avg20": float(np.mean(prog.recent)) if prog.recent else float("nan"), "wall_s": wall}
    if cfg.ladder_episodes:  # eval.json, and a copy per training budget (a run resumed on to more steps keeps both)
        summary["table1"] = ladder_table(agent, cfg, os.path.join(run_dir, "eval.json"))
        shutil.copyfile(os.path.join(run_dir, "eval.json"), os.path.join(run_dir, f"eval_s{cfg.steps}.json"))
    return summary


# metrics.csv, one row per log step: episode_return/length are means over the episodes that ended in the
# window (the previous value is repeated if none did); return_avg20 is the mean of the last 20 episodes
# (the key metric); eval_return is the mean return of greedy episodes (blank between evaluations);
# losses are means over the window's updates; sps/ups are env steps and updates per second over the
# window; wall is seconds since the run began.
METRIC_FIELDS = ["env_step", "updates", "episodes", "episode_return", "return_avg20", "eval_return", "episode_length",
                 "wm", "dec", "rew", "con", "dyn", "rep", "actor", "critic", "entropy", "ret", "ret_scale",
                 "sps", "ups", "wall"]
TIMING_FIELDS = ("sps", "ups", "wall")  # the only columns that differ between two runs of one seed


class RunLog:
    """metrics.csv, one row per log_every env steps (METRIC_FIELDS), and the progress bar. Between rows it
    gathers a window: the returns and lengths of the episodes that ended, each update's losses and, if one
    ran, the greedy evaluation's return."""

    def __init__(self, cfg: Config, run_dir: str, prog: Progress):
        self.cfg, self.path = cfg, os.path.join(run_dir, "metrics.csv")
        self.ep_ret, self.ep_len = np.zeros(cfg.num_envs), np.zeros(cfg.num_envs, int)  # the running episodes
        self.returns, self.lengths, self.losses, self.steps, self.eval_return = [], [], [], 0, None
        self.t_start, self.t, self.last_log, self.last_return = time.time() - prog.wall, time.time(), prog.step, float("nan")
        self.bar = None if cfg.quiet else tqdm(total=cfg.steps, initial=prog.step, unit="step", dynamic_ncols=True)

    def elapsed(self) -> float:
        """Seconds the run has trained, earlier processes of a resumed run included."""
        return time.time() - self.t_start

    def env_step(self, prog: Progress, reward: np.ndarray, first: np.ndarray, done: np.ndarray) -> None:
        """Fold one step of the envs ((E,) arrays) into the running episodes; the ones that ended go to the
        window and to prog (episode count, last 20 returns)."""
        self.ep_ret, self.ep_len = np.where(first, 0.0, self.ep_ret + reward), np.where(first, 0, self.ep_len + 1)
        ended = self.ep_ret[done].tolist()
        self.returns += ended
        self.lengths += self.ep_len[done].tolist()
        prog.recent, prog.episodes = (prog.recent + ended)[-20:], prog.episodes + len(ended)
        self.steps += len(done)
        if self.bar is not None:
            self.bar.update(len(done))

    def maybe_write(self, prog: Progress) -> None:
        """A row every log_every env steps and at the last step; the bar shows its return."""
        if prog.step - self.last_log >= self.cfg.log_every or prog.step >= self.cfg.steps:
            self.last_return, self.last_log = self.write(prog), prog.step
            if self.bar is not None:
                avg20 = np.mean(prog.recent) if prog.recent else 0
                self.bar.set_postfix(ret=f"{self.last_return:.1f}", avg20=f"{avg20:.1f}", ups=prog.updates)

    def write(self, prog: Progress) -> float:
        """Append one row (means over the window) and start a new window. -> the row's episode return."""
        now = time.time()
        dt = max(now - self.t, 1e-9)
        ret = float(np.mean(self.returns)) if self.returns else self.last_return
        losses = {k: float(np.mean([l[k] for l in self.losses])) for k in self.losses[0]} if self.losses else {}
        row = {"env_step": prog.step, "updates": prog.updates, "episodes": prog.episodes, "episode_return": ret,
               "return_avg20": float(np.mean(prog.recent)) if prog.recent else float("nan"),
               "eval_return": self.eval_return,
               "episode_length": float(np.mean(self.lengths)) if self.lengths else float("nan"),
               **losses, "sps": self.steps / dt, "ups": len(self.losses) / dt, "wall": now - self.t_start}
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([f"{row[k]:.6g}" if isinstance(row.get(k), float) else row.get(k, "")
                                    for k in METRIC_FIELDS])
        self.returns, self.lengths, self.losses, self.steps, self.t, self.eval_return = [], [], [], 0, now, None
        return ret

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def make_env(env_id: str, task: str = "stone") -> gym.Env:
    """One env. VoxelMine needs envs.py (imported only here so CartPole works without it)."""
    kwargs = {}
    if env_id.startswith("VoxelMine"):
        import envs  # noqa: F401  registers VoxelMine-v0
        kwargs["task"] = task
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as e:
        raise ValueError(f"Cannot make env {env_id!r}: {e}") from None


def make_vector_env(cfg: Config) -> gym.vector.VectorEnv:
    """cfg.num_envs copies in a SyncVectorEnv; auto-reset on the step after an episode ends."""
    envs = gym.vector.SyncVectorEnv([lambda: make_env(cfg.env, cfg.task) for _ in range(cfg.num_envs)],
                                    autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    if not isinstance(envs.single_action_space, gym.spaces.Discrete):
        raise ValueError(f"Discrete actions only: {cfg.env} has action space {envs.single_action_space}")
    return envs


def train_seeds(cfg: Config, step: int) -> list:
    """Reset seeds of the num_envs training envs at env step `step` (0, or where a resumed run goes
    on). VoxelMine: training worlds only (envs.train_world; its later resets draw training worlds
    themselves), never a tuning or evaluation world."""
    if cfg.env.startswith("VoxelMine"):
        import envs
        return [envs.train_world(cfg.seed, step + i) for i in range(cfg.num_envs)]
    return [cfg.seed + 1_000_003 * step + i for i in range(cfg.num_envs)]


def pick_device(name: str) -> torch.device:
    """--device auto | cpu | cuda -> a torch device, with a clear error where CUDA is asked for and absent."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda asked for, but torch sees no CUDA device")
    if name not in ("cpu", "cuda"):
        raise ValueError(f"--device must be auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def save_checkpoint(path: str, obj: dict) -> None:
    """Write atomically: a temp file in the same folder, then os.replace."""
    tmp = path + ".tmp"
    torch.save(obj, tmp)
    os.replace(tmp, path)


def keep_csv_rows(path: str, max_step: int) -> None:
    """On resume, drop metrics rows logged after the checkpoint (they will be logged again)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([rows[0]] + [r for r in rows[1:] if int(r[0]) <= max_step])


# -- evaluation (held-out seeds) -------------------------------------------------------------------
def heldout_seed(cfg: Config, i: int) -> int:
    """Seed of the i-th held-out episode of greedy evaluation and plots (never a training seed).
    VoxelMine: a tuning world (envs.TUNE_WORLDS), so the Table 1 worlds stay unseen."""
    if cfg.env.startswith("VoxelMine"):
        import envs
        return envs.TUNE_WORLDS[(100 * cfg.seed + i) % len(envs.TUNE_WORLDS)]
    return 2 ** 20 + 100 * cfg.seed + i


class Policy:
    """A trained agent behind envs.evaluate's policy protocol (reset(env, obs), act(obs)) for one env:
    keeps the RSSM state and the previous action; a ~ π (greedy: the mode of π)."""

    def __init__(self, agent: Agent, greedy: bool = False):
        self.agent, self.greedy = agent, greedy
        self.reset()

    def reset(self, env=None, obs=None) -> None:
        self.state, self.prev, self.first = self.agent.wm.rssm.initial(1, self.agent.device), 0, True

    def act(self, obs, reward: float = 0.0, terminal: bool = False) -> int:
        """obs of one env -> action index. reward, terminal: r_t and terminal_t of the step that produced obs;
        they only fill self.row, the replay-layout row of this step (collect_episode keeps it)."""
        batched = ({k: np.asarray(v)[None] for k, v in obs.items()} if isinstance(obs, dict)
                   else np.asarray(obs)[None])  # a leading axis of one env
        self.row = make_row(batched, np.array([self.prev]), np.array([reward]), np.array([self.first]),
                            np.array([terminal]), self.agent.num_actions)
        t = to_torch(self.row, self.agent.obs_space, self.agent.device)
        self.state, action = self.agent.act(self.state, t["obs"], t["action"], t["is_first"], greedy=self.greedy)
        self.prev, self.first = int(action[0].argmax()), False
        return self.prev


def collect_episode(agent: Agent, cfg: Config, seed: int, max_len: int, greedy: bool = False) -> tuple:
    """A held-out episode (fresh env, seed not used in training) with the current policy (greedy: its mode).

    -> (replay-layout rows {'obs/<key>': (L, ...), 'action': (L, A), ...} as numpy arrays, episode return)."""
    env, policy, rows, ret = make_env(cfg.env, cfg.task), Policy(agent, greedy), [], 0.0
    obs, _ = env.reset(seed=seed)
    reward, term = 0.0, False
    for _ in range(max_len):
        action = policy.act(obs, reward, term)
        rows.append(policy.row)
        obs, reward, term, trunc, _ = env.step(action)
        ret += float(reward)
        if term or trunc:
            break
    env.close()
    return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}, ret


def evaluate(agent: Agent, cfg: Config, episodes: int, max_len: int = 100_000) -> float:
    """Mean return of `episodes` greedy episodes on held-out seeds (heldout_seed, never trained on).
    Runs on a fork of torch's RNG, so evaluating does not change the training run."""
    with torch.random.fork_rng(devices=[]):
        returns = [collect_episode(agent, cfg, heldout_seed(cfg, i), max_len, greedy=True)[1]
                   for i in range(episodes)]
    return float(np.mean(returns))


@torch.no_grad()
def open_loop_prediction(wm: WorldModel, seq: dict, obs_space: gym.Space, context: int) -> dict:
    """Observe the first `context` steps, then roll the prior with the real actions (no observations)
    and decode. seq: {'obs/<key>': (L, ...), 'action': (L, A), 'is_first': (L,)} ->
    {key: (L - context, ...) predictions} for steps context..L-1."""
    t = to_torch({k: v[None] for k, v in seq.items()}, obs_space, next(wm.parameters()).device)
    states, _, _ = wm.rssm.observe(wm.encoder({k: v[:, :context] for k, v in t["obs"].items()}),
                                   t["action"][:, :context], t["is_first"][:, :context])
    state, feats = {k: v[:, -1] for k, v in states.items()}, []
    for i in range(context, t["action"].shape[1]):
        state, _ = wm.rssm.img_step(state, t["action"][:, i])
        feats.append(wm.rssm.feat(state))
    if not feats:
        return {}
    pred = wm.decoder.predict(torch.stack(feats, 1))  # {key: (1, L - context, ...)}
    return {k: v[0].cpu().numpy() for k, v in pred.items()}


# -- reporting: plots and RWM Table 1 --------------------------------------------------------------
def plot_returns(csv_path: str, png_path: str, title: str) -> None:
    """Episode return (mean over each log window) against env steps."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    with open(csv_path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["episode_return"] not in ("", "nan")]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([int(r["env_step"]) for r in rows], [float(r["episode_return"]) for r in rows])
    ax.set(xlabel="env steps", ylabel="episode return", title=f"dreamer_lite on {title}")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)


def plot_open_loop(agent: Agent, cfg: Config, png_path: str, max_len: int = 100, context: int = 5) -> None:
    """Decoded open-loop imagination against reality on a held-out episode (observed for `context` steps,
    then imagined with the real actions): one panel per vector dimension (first 8), a truth/prediction
    frame pair per image key, per-step accuracy per id key."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    seq, _ = collect_episode(agent, cfg, seed=heldout_seed(cfg, 10_000), max_len=max_len)
    ctx = min(context, len(seq["is_first"]) - 1)
    pred = open_loop_prediction(agent.wm, seq, agent.obs_space, ctx)
    panels = []
    for key, sp in space_dict(agent.obs_space).items():
        kind = obs_kind(sp)
        if kind == "vector":
            panels += [(key, kind, i) for i in range(min(8, math.prod(sp.shape)))]
        else:
            panels.append((key, kind, 0))
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 1.8 * len(panels)), squeeze=False)
    steps = np.arange(len(seq["is_first"]))
    for ax, (key, kind, i) in zip(axes[:, 0], panels):
        truth = seq[f"obs/{key}"]
        if kind == "vector":
            ax.plot(steps, truth.reshape(len(steps), -1)[:, i], "k", label="real")
            if key in pred:
                ax.plot(steps[ctx:], pred[key].reshape(len(pred[key]), -1)[:, i], "r--", label="imagined")
            ax.axvline(ctx - 0.5, color="gray", lw=0.8)
            ax.set_ylabel(f"{key}[{i}]")
            if i == 0:
                ax.legend(loc="upper right", fontsize=7)
        elif kind == "ids" and key in pred:
            acc = (pred[key].reshape(len(pred[key]), -1) == truth[ctx:].reshape(len(pred[key]), -1)).mean(-1)
            ax.plot(steps[ctx:], acc, "r")
            ax.set(ylabel=f"{key} acc", ylim=(0, 1.05))
            ax.axvline(ctx - 0.5, color="gray", lw=0.8)
        elif kind == "image" and key in pred:
            last = len(steps) - 1
            ax.imshow(np.concatenate([truth[last], pred[key][-1].astype(np.uint8)], 1))
            ax.set(title=f"{key} at step {last}: real | imagined", xticks=[], yticks=[])
    axes[-1, 0].set_xlabel(f"step (observed until the grey line, then open-loop with real actions)")
    fig.tight_layout()
    fig.savefig(png_path, dpi=90)
    plt.close(fig)


def ladder_table(agent: Agent, cfg: Config, path: str) -> dict:
    """RWM paper Table 1 for a VoxelMine agent: SR / SL / SVR per task from one set of episodes
    (envs.evaluate_ladder's protocol: task diamond, episodes go on past each success), sampled actions as
    in training, seeds ladder_seed ... Writes path (JSON) and returns {task: {SR, SL, SVR, episodes}}."""
    import envs
    t = time.time()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.ladder_seed)
        ev = envs.evaluate(Policy(agent), "diamond", cfg.ladder_episodes, cfg.ladder_seed, end_on_success=False)
    table = envs.ladder_metrics(ev["per_episode"])
    deaths = dict(collections.Counter(e["death_cause"] for e in ev["per_episode"] if e["died"]))
    with open(path, "w") as f:
        json.dump({"agent": "dreamer_lite", "seed": cfg.seed, "steps": cfg.steps, "episodes": cfg.ladder_episodes,
                   "max_steps": 3000,
                   "seeds": [cfg.ladder_seed, cfg.ladder_seed + cfg.ladder_episodes - 1], "wall_s": time.time() - t,
                   "table1": table, "death_causes": deaths, "mean_return": ev["mean_return"]}, f, indent=1)
    return table


# -- profile tooling (not in the paper: where one update's time goes, for speed work) --------------
def random_replay(envs: gym.vector.VectorEnv, cfg: Config, steps: int, rng: np.random.Generator) -> Replay:
    """A Replay of `steps` uniform-random steps per env on training worlds (what prefill collects)."""
    n, num_actions = cfg.num_envs, envs.single_action_space.n
    replay, (obs, _) = Replay(steps, n, rng), envs.reset(seed=train_seeds(cfg, 0))
    first, prev = np.ones(n, bool), np.zeros(n, int)
    for _ in range(steps):
        a = rng.integers(0, num_actions, n)
        obs_next, _, term, trunc, _ = envs.step(a)
        replay.add(make_row(obs, prev, np.zeros(n), first, np.zeros(n, bool), num_actions))
        obs, prev, first = obs_next, a, term | trunc
    return replay


def profile_update(cfg: Config, warmup: int = 3) -> dict:
    """Time cfg.profile updates at cfg's settings on a replay of random-policy steps, phase by phase.

    The phases are timed by wrapping the methods an update calls (the update itself is unchanged):
    observe loop (RSSM.observe), encoder, world-model heads and KL (the rest of WorldModel.loss), each
    backward, each optimiser step, imagination (WorldModel.imagine) and the actor-critic losses (the rest
    of imagined_losses). -> {phase: ms per update}, with 'other' (clipping, EMA, batching) and 'total'."""
    validate(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    device, rng = pick_device(cfg.device), np.random.default_rng(cfg.seed)
    envs = make_vector_env(cfg)
    agent = Agent(envs.single_observation_space, envs.single_action_space.n, cfg, device)
    replay = random_replay(envs, cfg, max(cfg.prefill, cfg.seq_len), rng)
    envs.close()
    times = collections.Counter()

    def timed(name: str, fn: Callable) -> Callable:
        def call(*args, **kw):
            t = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                times[name] += time.perf_counter() - t
        return call

    global backward_one_thread  # an update calls it twice: the world model's loss, then the actor-critic's
    plain_backward, which = backward_one_thread, ["ac backward"]

    def backward_one_thread(loss):
        which[0] = "wm backward" if which[0] == "ac backward" else "ac backward"
        timed(which[0], plain_backward)(loss)
    wm = agent.wm
    wm.rssm.observe = timed("observe loop", wm.rssm.observe)
    wm.encoder.forward = timed("encoder", wm.encoder.forward)
    wm_loss, wm.imagine = timed("wm loss", agent.wm_loss), timed("imagination", wm.imagine)
    agent.wm_loss, agent.ac_losses = wm_loss, timed("ac loss", agent.ac_losses)
    for name, opt in (("wm optimiser", agent.opt_wm), ("ac optimisers", agent.opt_actor), ("ac optimisers", agent.opt_critic)):
        opt.step = timed(name, opt.step)
    try:
        batches = [to_torch(replay.sample(cfg.batch_size, cfg.seq_len), agent.obs_space, device)
                   for _ in range(warmup + cfg.profile)]
        for i, batch in enumerate(batches):
            if i == warmup:
                times.clear()
            t = time.perf_counter()
            agent.update(batch)
            times["total"] += time.perf_counter() - t
    finally:
        backward_one_thread = plain_backward
    ms = {k: 1e3 * v / cfg.profile for k, v in times.items()}
    ms["heads and KL"] = ms.pop("wm loss") - ms["observe loop"] - ms["encoder"]
    ms["actor-critic losses"] = ms.pop("ac loss") - ms["imagination"]
    order = ["encoder", "observe loop", "heads and KL", "wm backward", "wm optimiser", "imagination",
             "actor-critic losses", "ac backward", "ac optimisers"]
    out = {k: ms[k] for k in order}
    out["other"] = ms["total"] - sum(out.values())
    out["total"] = ms["total"]
    return out


def profile_table(cfg: Config, ms: dict) -> str:
    """The profile as a Markdown table (ms per update and share of the total)."""
    lines = [f"{cfg.env}, batch {cfg.batch_size}x{cfg.seq_len}, {cfg.imag_starts or cfg.batch_size * cfg.seq_len} "
             f"imagination starts, horizon {cfg.horizon}, {torch.get_num_threads()} threads, {cfg.profile} updates",
             "", "| phase | ms / update | share |", "|---|---:|---:|"]
    lines += [f"| {k} | {v:.1f} | {100 * v / ms['total']:.0f}% |" for k, v in ms.items() if k != "total"]
    return "\n".join(lines + [f"| total | {ms['total']:.1f} | 100% |"])


# -- main ------------------------------------------------------------------------------------------
def main(argv=None) -> None:
    cfg = parse_config(argv)
    try:
        if cfg.profile:
            print(profile_table(cfg, profile_update(cfg)))
            return
        summary = train(cfg)
    except (ValueError, FileNotFoundError, FloatingPointError) as e:
        raise SystemExit(f"error: {e}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()

"""Curiosity baselines of the AWML paper (Kim et al., ICML 2020), and the comparison sweep.

Read with the AWML paper (arXiv:2007.07853), Section 6, Tables 1-2, Figures 3-4 and Section 7's Figure 5a
(the baselines' formulas are the paper's Appendix C, which is missing: each class names its original source).
Every method runs gamma_progress.train (Algorithm 1) with the same world model and only swaps the
curiosity signal, so validation losses are comparable.

Run: python baselines.py --method rnd                       (one run, same flags as gamma_progress.py)
     python baselines.py compare --quick --workers 2        (methods x worlds x behaviours x seeds)
     python baselines.py compare --preset full --workers 2  (all 8 behaviours of both worlds, 3 seeds, 20,000 steps)
     python baselines.py ladder                             (Algorithm 1 as printed -> our defaults, row by row)
"""
import argparse
import csv
import dataclasses
import json
import os
import sys
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn

import envs
import gamma_progress as gp
from gamma_progress import arg

# -- config ------------------------------------------------------------------------------------------

METHODS = ("gamma", "delta", "rnd", "disagreement", "adversarial", "random")


@dataclass
class Config(gp.Config):
    method: str = arg("rnd", "the curiosity signal (Section 6): γ-Progress (gamma), δ-Progress (delta, Eq. 3), RND, "
                             "Disagreement (Eq. 9), Adversarial (Eq. 8) or random gaze", choices=METHODS)
    delta: int = arg(1, "δ-Progress: θ_old is the world model δ updates ago (Eq. 3; the paper uses 1..3)")
    ensemble: int = arg(3, "Disagreement: N world models (the paper's best, N = 3)")
    out: str = arg("runs/baselines", "parent folder of the run folder")


# -- curiosity signals ---------------------------------------------------------------------------------
# Each is a gp.Signal: reward(x, a) -> (B,) for fresh windows x (B, W, D), a (B, W - 1); score(x, a), the same
# without side effects; before_update() / update(x, a) around every world-model step on the batch b_j;
# trains_controller; state_dict / load_state_dict for checkpoints. With --q-reward current (the default) the
# DQN replays every signal's windows with their score under its current state, the same rule for all.


class DeltaProgress(gp.GammaProgress):
    """δ-Progress (Eq. 3; Achiam & Sastry 2017, Graves et al. 2017): θ_new = θ_k, θ_old = θ_{k-δ}, the
    world model δ updates ago; reward L(θ_old) - L(θ_new), per window or per group as γ-Progress's
    (group_rate). Keeps exactly δ snapshots θ_{k-δ}..θ_{k-1} (memory O(δ), the limitation Section 4 names)."""

    def __init__(self, world_model, delta=1, ce_weight=1.0, group_rate=0.01):
        super().__init__(world_model, gamma=0.0, ce_weight=ce_weight, group_rate=group_rate)  # as γ-Progress
        self.delta = delta
        self.snapshots = deque(maxlen=delta)  # state dicts, oldest first

    def before_update(self):
        self.snapshots.append({k: v.clone() for k, v in self.theta_new.state_dict().items()})  # θ_{k-1}

    @torch.no_grad()
    def update(self, x, a):
        self.theta_old.load_state_dict(self.snapshots[0])  # θ_{k-δ} (θ_0 until δ updates have happened)

    def state_dict(self):
        return {**super().state_dict(), "snapshots": list(self.snapshots)}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        self.snapshots = deque(state["snapshots"], maxlen=self.delta)


class Adversarial(gp.Signal):
    """Adversarial curiosity (Eq. 8; Stadie et al. 2015, Pathak et al. 2017): reward = the current world
    model's ℓ2 prediction loss on the latest window (Section 6), i.e. L(θ_new)'s masked position error
    Σ_t' Σ_i m_t',i ||ĉ_t',i - c_t',i||², without the mask cross-entropy. world_model: θ_new (its
    loss(x, a, ce_weight) -> (K, B)); x (B, W, D), a (B, W - 1) -> (B,)."""

    def __init__(self, world_model):
        self.theta_new = world_model

    @torch.no_grad()
    def score(self, x, a):
        return self.theta_new.loss(x, a, ce_weight=0.0).sum(0)  # Section 6: "the ℓ2 prediction loss"


class RandomGaze(gp.Signal):
    """Random: uniform actions among the 9 rotations; the controller is never trained (the loop skips
    its updates); the reward is 0 (nothing reads it)."""

    trains_controller = False

    def score(self, x, a):
        return x.new_zeros(len(x))


class RunningMeanStd:
    """Running mean and variance (Chan et al. parallel update), as in RND's reference code."""

    def __init__(self, shape=()):
        self.mean, self.var, self.count = np.zeros(shape), np.ones(shape), 1e-4

    def update(self, x):  # x (N, *shape)
        m, v, n = x.mean(0), x.var(0), len(x)
        delta, total = m - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + v * n + delta ** 2 * self.count * n / total) / total
        self.count = total


class RND(gp.Signal):
    """Random Network Distillation (Burda et al. 2018): a frozen random target f and a trained
    predictor g on the (running-normalised, clipped to ±5) latest observation; reward ||g(x) - f(x)||².
    Burda et al. divide it by the running std of the discounted intrinsic return; here the training loop's
    RewardScale divides it by its running RMS, as it does every other signal, so it is normalised once and
    the same way as the methods it is compared with. obs_dim: D; out_dim: f's and g's output width.
    reward(x, a) (updates the observation statistics) and score(x, a): x (B, W, D) -> (B,)."""

    def __init__(self, obs_dim, out_dim=64, lr=1e-4, seed=0, device="cpu"):
        g = torch.Generator().manual_seed(seed + 1)
        mlp = lambda: nn.Sequential(nn.Linear(obs_dim, 128), nn.ReLU(), nn.Linear(128, out_dim))  # noqa: E731
        self.target, self.predictor = mlp(), mlp()
        with torch.no_grad():
            for p in self.target.parameters():
                p.copy_(torch.randn(p.shape, generator=g) / np.sqrt(p.shape[-1]))
        self.target.requires_grad_(False).to(device)
        self.predictor.to(device)
        self.opt = torch.optim.Adam(self.predictor.parameters(), lr=lr, fused=True)
        self.obs_rms = RunningMeanStd(obs_dim)

    def _norm(self, obs):  # (B, D)
        mean, std = (torch.as_tensor(v, dtype=obs.dtype, device=obs.device)
                     for v in (self.obs_rms.mean, np.sqrt(self.obs_rms.var) + 1e-8))
        return ((obs - mean) / std).clamp(-5, 5)

    def error(self, obs):
        """(B,) squared prediction error on observations (B, D)."""
        z = self._norm(obs)
        return ((self.predictor(z) - self.target(z)) ** 2).sum(-1)

    @torch.no_grad()
    def reward(self, x, a):
        self.obs_rms.update(x[:, -1].cpu().numpy())  # the observation each window ends with
        return self.score(x, a)  # raw: RewardScale is its only normalisation

    @torch.no_grad()
    def score(self, x, a):
        return self.error(x[:, -1])

    def update(self, x, a):
        loss = self.error(x[:, -1]).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()

    def state_dict(self):
        return {"predictor": self.predictor.state_dict(), "target": self.target.state_dict(), "opt": self.opt.state_dict(),
                "obs_rms": vars(self.obs_rms)}  # plain data, no classes

    def load_state_dict(self, s):
        self.predictor.load_state_dict(s["predictor"]), self.target.load_state_dict(s["target"])
        self.opt.load_state_dict(s["opt"])
        vars(self.obs_rms).update(s["obs_rms"])


class Disagreement(gp.Signal):
    """Disagreement (Pathak et al. 2019, Eq. 9): N world models trained on bootstrapped resamples of
    each batch; reward = variance across members of the outputs that the world-model loss L scores: the
    positions of the agents in view (m = 1) and the mask probabilities of all real agents, summed over
    the output window, agents and components. make_model() -> a fresh world model (forward, targets,
    loss, slot_valid as gp.ComponentWorldModel's). x (B, W, D), a (B, W - 1) -> (B,)."""

    def __init__(self, make_model, n=3, lr=1e-3, seed=0, device="cpu"):
        self.members = [make_model().to(device) for _ in range(n)]  # independent initialisations
        self.opts = [torch.optim.Adam(m.parameters(), lr=lr, fused=True) for m in self.members]
        self.gen = torch.Generator().manual_seed(seed + 2)  # bootstrap draws on the CPU, the same on any device

    @torch.no_grad()
    def score(self, x, a):
        pos, logit = zip(*(member(x, a) for member in self.members))  # N x (K, B, τ_out, S, 2), N x (K, B, τ_out, S)
        _, m = self.members[0].targets(x)  # (K, B, τ_out, S): L scores an agent's position only where m = 1
        var_pos = torch.stack(pos).var(0, unbiased=False).sum(-1) * m  # Eq. 9 on the scored positions
        var_mask = torch.sigmoid(torch.stack(logit)).var(0, unbiased=False)
        return ((var_pos + var_mask) * self.members[0].slot_valid[:, None, None]).sum((0, 2, 3))  # (B,)

    def update(self, x, a):
        for m, opt in zip(self.members, self.opts):
            idx = torch.randint(len(x), (len(x),), generator=self.gen)  # bootstrap
            loss = m.loss(x[idx], a[idx]).sum(0).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

    def state_dict(self):
        return {"members": [m.state_dict() for m in self.members], "opts": [o.state_dict() for o in self.opts],
                "gen": self.gen.get_state()}

    def load_state_dict(self, s):
        for m, o, ms, os_ in zip(self.members, self.opts, s["members"], s["opts"]):
            m.load_state_dict(ms), o.load_state_dict(os_)
        self.gen.set_state(s["gen"])


def make_signal(world_model, cfg):
    """The curiosity signal of cfg.method for the world model θ_new."""
    if cfg.method == "gamma":
        return gp.gamma_signal(world_model, cfg)
    if cfg.method == "delta":
        return DeltaProgress(world_model, cfg.delta, cfg.reward_mask_weight, cfg.group_rate)  # same averaging as γ
    if cfg.method == "adversarial":
        return Adversarial(world_model)
    if cfg.method == "random":
        return RandomGaze()
    device = world_model.slot_valid.device  # every signal lives where θ_new does
    if cfg.method == "rnd":
        return RND(envs.OBS_DIM, seed=cfg.seed, device=device)
    return Disagreement(lambda: gp.ComponentWorldModel(**world_model.init_args), cfg.ensemble, cfg.wm_lr, cfg.seed,
                        device)


def run_dir(cfg):
    """<out>/<method>/<run name>: one folder per method, so methods never overwrite each other."""
    return gp.run_dir(dataclasses.replace(cfg, out=os.path.join(cfg.out, cfg.method)))


def run_one(cfg):
    """One AWML run with cfg.method's signal; returns its summary."""
    return gp.train(dataclasses.replace(cfg, out=os.path.join(cfg.out, cfg.method)), make_signal=make_signal,
                    method=cfg.method)


# -- the comparison sweep (Section 6): methods x worlds x behaviours x seeds, run in parallel (ours) ------

SWEEP_PRESETS = {  # quick: 2 animate behaviours, deterministic, 3 seeds, reduced steps; full: the paper's 8 behaviours
    # (4 animate x deterministic/stochastic, Table 2's denominators) at laptop scale; paper: its 10 seeds and steps
    "quick": dict(methods=METHODS, worlds=("mixture", "noise"), animates=("chasing", "reaching"), variants=("det",),
                  seeds=3, random_seeds=3, steps=10_000),
    "full": dict(methods=METHODS, worlds=("mixture", "noise"), animates=envs.ANIMATE, variants=("det", "stoch"),
                 seeds=3, random_seeds=10, steps=gp.Config.steps),
    "paper": dict(methods=METHODS, worlds=("mixture", "noise"), animates=envs.ANIMATE, variants=("det", "stoch"),
                  seeds=10, random_seeds=10, steps=gp.PRESETS["paper"]["steps"]),
}
SWEEP_FLAGS = ("methods", "worlds", "animates", "variants", "seeds", "random_seeds", "steps")  # each overrides its preset
# value. Random runs 10 seeds in the full sweep: its spread over them sets Table 2's band (3 seeds is too few for a s.d.)


def sweep_out(preset):
    """Default sweep folder: runs/baselines/compare for quick (and sweeps given flag by flag), compare_<preset>
    otherwise, so presets with other steps never meet each other's runs."""
    return os.path.join("runs", "baselines", "compare" if preset == "quick" else f"compare_{preset}")


def sweep_configs(sweep_dir, methods, worlds, animates, variants, seeds, steps, random_seeds=None, **overrides):
    """One Config per method x world x animate x variant x seed (Random: random_seeds seeds, default `seeds`),
    each in <sweep_dir>/<method>/<run>."""
    return [Config(method=m, world=w, animate=an, stochastic=v == "stoch", seed=s, steps=steps, out=sweep_dir,
                   **{"threads": 1, "quiet": True, **overrides})  # one thread per worker: workers fill the cores
            for m in methods for w in worlds for an in animates for v in variants
            for s in range(random_seeds or seeds if m == "random" else seeds)]


def _done(cfg):
    return os.path.exists(os.path.join(run_dir(cfg), "summary.json"))


# config.json fields that do not change a run's numbers (out: a sweep folder moved elsewhere holds the same runs)
IGNORED_FIELDS = ("quiet", "resume", "out")
# fields that config.json files written before their removal hold, with the value the code now always uses
REMOVED_FIELDS = {"gamma_fast": 0.0, "credit_frames": "shown", "rnd_dim": 64}
# fields added with a default that runs from before them did not have, with the value those runs had
OLDER_DEFAULTS = {"bounded": False}
SWEEP_AXES = ("method", "world", "animate", "stochastic", "seed", "steps", "out", "name")  # not for --set


def stale_runs(configs):
    """Run folders whose config.json differs from the config the sweep would run there (a finished run
    is reused only if it ran the same config). A field the stored config lacks was added later and reads
    as its default (new fields default to the old behaviour) or, for OLDER_DEFAULTS, as what runs before
    it did. Returns a list of (run folder, first
    differing field)."""
    stale = []
    defaults = {**REMOVED_FIELDS, **json.loads(json.dumps(dataclasses.asdict(type(configs[0])()))),
                **OLDER_DEFAULTS} if configs else {}
    for c in configs:
        path = os.path.join(run_dir(c), "config.json")
        if not os.path.exists(path):
            continue
        with open(path) as f:
            have = {**defaults, **json.load(f)}
        want = json.loads(json.dumps({**REMOVED_FIELDS, **dataclasses.asdict(dataclasses.replace(
            c, out=os.path.join(c.out, c.method))), "method": c.method}))
        diff = [k for k in sorted(set(want) | set(have)) if k not in IGNORED_FIELDS and want.get(k) != have.get(k)]
        if diff:
            stale.append((run_dir(c), diff[0]))
    return stale


def _run_quietly(cfg):
    if not _done(cfg):  # another sweep on the same folder may have finished it meanwhile
        torch.set_num_threads(cfg.threads)
        run_one(dataclasses.replace(cfg, resume=True))  # a run killed part-way goes on from its last checkpoint
    return run_dir(cfg)


def run_sweep(configs, workers=1, ray_address=None):
    """Run the configs whose summary.json is missing, in `workers` processes (or on a Ray cluster), seed by
    seed (every method and cell of seed 0 first), so an interrupted sweep leaves complete seeds to aggregate."""
    todo = sorted((c for c in configs if not _done(c)), key=lambda c: c.seed)
    print(f"{len(configs) - len(todo)} runs done, {len(todo)} to go")
    if not todo:
        return
    if ray_address is not None:
        return run_sweep_ray(todo, workers, ray_address)
    import multiprocessing as mp
    from tqdm import tqdm
    with mp.get_context("spawn").Pool(workers) as pool:
        for _ in tqdm(pool.imap_unordered(_run_quietly, todo), total=len(todo), desc="sweep", unit="run"):
            pass


# Ray: the code reaches the workers through the runtime environment (a folder holding only the scripts a
# run imports and requirements.txt, whatever else lies in the clone: a venv, run outputs), and each task
# sends its run folder back, so workers need no disk shared with the driver.
REPO = os.path.dirname(os.path.abspath(__file__))
RAY_CODE = ("envs.py", "gamma_progress.py", "baselines.py", "requirements.txt")


def run_remote(cfg):
    """On a Ray worker: one run in a scratch folder. Returns {"files": {name: bytes} of its run folder
    (all but checkpoint.pt), "cwd": the worker's working directory}."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        local = dataclasses.replace(cfg, out=tmp)
        torch.set_num_threads(cfg.threads)
        run_one(local)
        d = run_dir(local)
        files = {}
        for name in os.listdir(d):
            if name != "checkpoint.pt":
                with open(os.path.join(d, name), "rb") as f:
                    files[name] = f.read()
    return {"files": files, "cwd": os.getcwd()}


def write_returned_run(cfg, files):
    """Driver side: write a run folder sent back by run_remote where the sweep expects it; config.json
    names the driver's folder (the worker's was a scratch one)."""
    d = run_dir(cfg)
    os.makedirs(d, exist_ok=True)
    for name, data in files.items():
        if name == "config.json":
            data = json.dumps({**json.loads(data), "out": os.path.join(cfg.out, cfg.method)}, indent=1).encode()
        if name != "summary.json":
            with open(os.path.join(d, name), "wb") as f:
                f.write(data)
    with open(os.path.join(d, "summary.json"), "wb") as f:  # last: a folder with summary.json is complete
        f.write(files["summary.json"])


def run_sweep_ray(todo, workers, address):
    """The sweep as Ray tasks (one CPU each, at most `workers` in flight) on a local instance (address '')
    or the cluster at `address`. Returns the workers' working directories."""
    import shutil
    import tempfile
    import ray
    from tqdm import tqdm
    with tempfile.TemporaryDirectory() as code:  # ray.init packs and uploads it
        for name in RAY_CODE:
            shutil.copy(os.path.join(REPO, name), code)
        ray.init(address=address or None, ignore_reinit_error=True, log_to_driver=False,
                 runtime_env={"working_dir": code})
    task, cwds = ray.remote(num_cpus=1)(run_remote), set()
    try:
        queue, running = list(todo), {}
        with tqdm(total=len(todo), desc="sweep (ray)", unit="run") as bar:
            while queue or running:
                while queue and len(running) < workers:
                    cfg = queue.pop(0)
                    running[task.remote(cfg)] = cfg
                (ref,), _ = ray.wait(list(running), num_returns=1)
                out = ray.get(ref)
                write_returned_run(running.pop(ref), out["files"])
                cwds.add(out["cwd"])
                bar.update(1)
    finally:
        ray.shutdown()
    print(f"ray: {len(todo)} runs; the workers ran in {sorted(cwds)}")
    return sorted(cwds)


def load_results(configs):
    """Per finished run: its identity, summary, validation curve of the animate behaviour and attention log."""
    results = []
    for c in filter(_done, configs):
        d = run_dir(c)
        with open(os.path.join(d, "summary.json")) as f:
            summary = json.load(f)
        with open(os.path.join(d, "metrics.csv")) as f:
            rows = list(csv.DictReader(f))
        seen = gp.load_seen(d)
        results.append(dict(method=c.method, world=c.world, behavior=c.animate + ("-stoch" if c.stochastic else ""),
                            seed=c.seed, final_loss=summary[f"final_val_{c.animate}"], ratio=summary["animate_noise_ratio"],
                            inanimate_ratio=animate_inanimate_ratio(seen), share=summary[f"share_q3_{c.animate}"],
                            curve=([int(r["step"]) for r in rows], [float(r[f"val_{c.animate}"]) for r in rows]),
                            seen=seen))
    return results


# -- Tables 1-2 and Figures 3-4 (Section 6) -----------------------------------------------------------


def quadrant_counts(seen):
    """seen (T,) visible quadrant per step (-1: none) -> (4,) steps each quadrant was in view."""
    return np.bincount(seen[seen >= 0], minlength=4)


def animate_inanimate_ratio(seen):
    """Table 2's attention ratio: steps with the animate quadrant (3) in view over the mean steps per inanimate
    quadrant (0-2). seen (T,) visible quadrant per step (-1: none) -> float."""
    # Section 6: "average animate/inanimate ratio" in both worlds, inanimate = static, periodic, noise (Figure 1)
    counts = quadrant_counts(seen)  # (4,)
    return float(counts[3] / max(counts[:3].mean(), 1))  # Noise world: 3 x Figure 4's animate/noise, same verdicts


def _group(results, **match):
    return [r for r in results if all(r[k] == v for k, v in match.items())]


def table1(results):
    """Table 1: mean ratio of end performance (1 / final animate validation loss) over Random's, with
    its standard error, per world and method. Per run: mean over Random's seeds of L_random divided by
    the run's L; mean and s.e. over all runs (behaviours x seeds) of the method in that world. A behaviour
    without a finished Random run (a sweep aggregated part-way) is left out, as in Table 2."""
    out = {}
    for world in dict.fromkeys(r["world"] for r in results):
        for method in dict.fromkeys(r["method"] for r in results):
            ratios = []
            for beh in dict.fromkeys(r["behavior"] for r in _group(results, world=world)):
                base = [r["final_loss"] for r in _group(results, world=world, behavior=beh, method="random")]
                if base:
                    ratios += [np.mean(base) / r["final_loss"]
                               for r in _group(results, world=world, behavior=beh, method=method)]
            if ratios:
                se = np.std(ratios, ddof=1) / np.sqrt(len(ratios)) if len(ratios) > 1 else float("nan")
                out[(world, method)] = (float(np.mean(ratios)), float(se))
    return out


def table2(results):
    """Table 2: per method, the fraction of behaviours with attentional indifference (Mixture world: the
    mean animate/inanimate attention ratio within 2 std of Random's) and with white-noise fixation (Noise
    world: more than 2 std below Random's); sample std over Random's seeds (Section 6)."""
    out = {}
    for method in dict.fromkeys(r["method"] for r in results):
        fails = {}
        for world, kind in (("mixture", "indifference"), ("noise", "fixation")):
            hits, n = 0, 0
            for beh in dict.fromkeys(r["behavior"] for r in _group(results, world=world)):
                base = [r["inanimate_ratio"] for r in _group(results, world=world, behavior=beh, method="random")]
                mine = [r["inanimate_ratio"] for r in _group(results, world=world, behavior=beh, method=method)]
                if not base or not mine:
                    continue
                # paper silent on the estimator: the sample std (ddof=1), as Random has 3 seeds here (paper: 10)
                mu, sd, m = np.mean(base), np.std(base, ddof=1) if len(base) > 1 else 0.0, np.mean(mine)
                hits += (abs(m - mu) <= 2 * sd) if kind == "indifference" else (m < mu - 2 * sd)
                n += 1
            fails[kind] = (int(hits), n)
        out[method] = fails
    return out


PAPER_TABLE1 = {"gamma": (7.83, 13.79), "delta": (2.2, 2.46), "rnd": (1.25, 0.85), "disagreement": (0.62, 0.76),
                "adversarial": (0.62, 0.59), "random": (1.0, 1.0)}
PAPER_TABLE2 = {"gamma": ("0/8", "0/8"), "delta": ("7/8", "0/8"), "rnd": ("2/8", "4/8"), "disagreement": ("0/8", "7/8"),
                "adversarial": ("0/8", "8/8"), "random": ("-", "-")}


def behaviour_table(results):
    """Per world x behaviour x method: mean and s.e. over seeds of the final animate validation loss
    (mean of the last 5 evaluations), the animate/noise attention ratio (Figure 4), the animate share of
    steps and the animate/inanimate ratio (Table 2)."""
    lines = ["| world | behaviour | method | final animate val loss | animate/noise attention | animate share "
             "| animate/inanimate |", "|---|---|---|---|---|---|---|"]
    for world in dict.fromkeys(r["world"] for r in results):
        for beh in dict.fromkeys(r["behavior"] for r in _group(results, world=world)):
            for m in dict.fromkeys(r["method"] for r in results):
                runs = _group(results, world=world, behavior=beh, method=m)
                if runs:
                    cells = mean_se_cells(runs, ("final_loss", "ratio", "share", "inanimate_ratio"))
                    lines.append(f"| {world} | {beh} | {m} | " + " | ".join(cells) + " |")
    return lines


def mean_se_cells(runs, keys=("final_loss", "ratio", "share")):
    """'mean ± s.e.' over runs of each key (default: final animate validation loss, animate/noise ratio, animate
    share)."""
    cells = []
    for key in keys:
        v = [r[key] for r in runs]
        se = np.std(v, ddof=1) / np.sqrt(len(v)) if len(v) > 1 else float("nan")
        cells.append(f"{np.mean(v):.3f} ± {se:.3f}")
    return cells


HEADLINE_HEADER = ("| method | Table 1, Mixture | Table 1, Noise | Table 2, indifference | Table 2, noise fixation "
                   "| animate |")


def headline_markdown(results):
    """Tables 1-2 and Figure 5a's animate share in one table, the one the README and the AWML guide publish:
    Table 1 mean (s.e.) [paper], Table 2 failed/tested [paper], the Mixture world's animate share."""
    t1, t2, shares = table1(results), table2(results), figure5a(results)
    lines = [HEADLINE_HEADER, "|---|---|---|---|---|---|"]
    for m in dict.fromkeys(r["method"] for r in results):
        cells = [f"{t1[(w, m)][0]:.2f} ({t1[(w, m)][1]:.2f}) [{p}]" if (w, m) in t1 else "-"
                 for w, p in zip(("mixture", "noise"), PAPER_TABLE1.get(m, ("?", "?")))]
        cells += [f"{t2[m][k][0]}/{t2[m][k][1]} [{p}]" for k, p in zip(("indifference", "fixation"),
                                                                       PAPER_TABLE2.get(m, ("?", "?")))]
        cells.append(f"{shares[m]['animate'][0]:.2f}" if m in shares else "-")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def tables_markdown(results):
    """tables.md: the published table (headline_markdown) and the per-behaviour table."""
    methods = list(dict.fromkeys(r["method"] for r in results))
    seeds = {m: len({r["seed"] for r in _group(results, method=m)}) for m in methods}  # seeds per method
    counts = ", ".join(f"{m} {n}" for m, n in seeds.items()) if len(set(seeds.values())) > 1 else str(seeds[methods[0]])
    lines = ["Tables 1-2 and Figure 5a's animate share (the README's table): Table 1, end performance over Random, "
             "mean (s.e.); Table 2, behaviours failed / tested; paper in brackets", "",
             *headline_markdown(results).splitlines(),
             "", f"Per behaviour: mean ± s.e. over seeds ({counts})", ""] + behaviour_table(results)
    return "\n".join(lines) + "\n"


def plot_sweep(results, sweep_dir):
    """Figure 3 (end performance bars, validation-loss curves) and Figure 4 (total animate attention
    bars, attention differential), one row per world. Bars: mean over seeds, error bars ±1 s.e. (none for one
    seed); curves: mean over behaviours and seeds; one key above the panels."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    methods = list(dict.fromkeys(r["method"] for r in results))
    worlds = list(dict.fromkeys(r["world"] for r in results))
    behs = list(dict.fromkeys(r["behavior"] for r in results))
    width = 0.8 / len(methods)
    for fig_name, bar_key, bar_label in (("figure3", "final_loss", "end performance\n(1 / final val loss)"),
                                          ("figure4", "ratio", "total animate attention\n(animate / noise steps)")):
        fig, axes = plt.subplots(len(worlds), 2, figsize=(11, 3.6 * len(worlds)), squeeze=False)
        for row, world in enumerate(worlds):
            ax = axes[row, 0]
            for i, m in enumerate(methods):
                vals = [[1 / r[bar_key] if bar_key == "final_loss" else r[bar_key]
                         for r in _group(results, world=world, behavior=b, method=m)] for b in behs]
                ax.bar(np.arange(len(behs)) + i * width, [np.mean(v) if v else 0 for v in vals], width,
                       yerr=[np.std(v) / np.sqrt(len(v)) if len(v) > 1 else 0 for v in vals], label=m)
            ax.set_xticks(np.arange(len(behs)) + 0.4 - width / 2, behs, rotation=30, ha="right", fontsize=8)
            ax.set(ylabel=bar_label, title=f"{world} world: mean over seeds, ±1 s.e.")
            ax = axes[row, 1]
            for m in methods:
                runs = _group(results, world=world, method=m)
                if not runs:  # a sweep aggregated part-way: no finished run of m in this world yet
                    continue
                if fig_name == "figure3":
                    steps = runs[0]["curve"][0]
                    ax.plot(steps, np.mean([r["curve"][1] for r in runs], 0), label=m)
                    ax.set(yscale="log", xlabel="env step", ylabel="animate validation loss")
                else:
                    n = min(len(r["seen"]) for r in runs)
                    if n >= 500:
                        d = np.mean([gp.attention_differential(r["seen"][:n]) for r in runs], 0)
                        ax.plot(np.arange(len(d)) + 500, d, label=m)
                    ax.axhline(0, color="gray", lw=0.5)
                    ax.set(xlabel="env step", ylabel="animate - others (500-step window)")
            ax.set_title(f"{world} world, mean over behaviours and seeds")
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="upper center", ncol=len(methods), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0, 1, 1 - 0.25 / fig.get_figheight()))
        fig.savefig(os.path.join(sweep_dir, f"{fig_name}.png"), dpi=100)
        plt.close(fig)


# -- Figure 5a: attention by behaviour class (Section 7) --------------------------------------------------
# The paper's Figure 5a is a pilot study of twelve people's gaze; its text gives no shares, only "In aggregate,
# gaze is similar to γ-Progress attention." So there is no human bar here: Figure 5a is our methods' shares.

CLASSES = ("animate", "noise", "periodic", "static")


def class_shares(seen, world="mixture"):
    """Share of each behaviour class (CLASSES) among the steps with a behaviour in view, so the shares sum to
    1 as gaze fixations do. seen (T,) visible quadrant per step (-1: none) -> {class: share}."""
    counts = quadrant_counts(seen)  # (4,)
    cls = np.array(["animate" if b == "{animate}" else b for b in envs.WORLDS[world]])  # (4,) class of quadrant k
    return {c: float(counts[cls == c].sum() / max(counts.sum(), 1)) for c in CLASSES}


def figure5a(results):
    """Per method: mean and s.e. of class_shares over its Mixture-world runs (behaviours x variants x seeds).
    -> {method: {class: (mean, se)}}."""
    out = {}
    for m in dict.fromkeys(r["method"] for r in results):
        runs = [class_shares(r["seen"]) for r in _group(results, world="mixture", method=m)]
        if runs:
            out[m] = {c: (float(np.mean([s[c] for s in runs])),
                          float(np.std([s[c] for s in runs], ddof=1) / np.sqrt(len(runs))) if len(runs) > 1 else 0.0)
                      for c in CLASSES}
    return out


def figure5a_markdown(rows):
    """figure5a's rows as a Markdown table, mean (s.e.) per class."""
    lines = ["Figure 5a: attention share by behaviour class, Mixture world (of the steps with a behaviour in view; "
             "mean (s.e.) over runs). The paper shows human gaze here and says only that in aggregate it is "
             "similar to γ-Progress attention; it gives no shares.", "",
             "| method | " + " | ".join(CLASSES) + " |", "|---" * (len(CLASSES) + 1) + "|"]
    for m, shares in rows.items():
        lines.append(f"| {m} | " + " | ".join(f"{shares[c][0]:.3f} ({shares[c][1]:.3f})" for c in CLASSES) + " |")
    return "\n".join(lines) + "\n"


def plot_figure5a(rows, path):
    """Figure 5a: per behaviour class one bar per method, error bars one s.e. over runs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    width, x = 0.8 / len(rows), np.arange(len(CLASSES))
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for i, (m, shares) in enumerate(rows.items()):
        ax.bar(x + i * width, [shares[c][0] for c in CLASSES], width, yerr=[shares[c][1] for c in CLASSES],
               capsize=2, label=m)
    ax.set_xticks(x + 0.4 - width / 2, list(CLASSES))
    ax.set(ylabel="share of steps in view", title="Mixture world attention by behaviour class (Figure 5a; "
                                                  "error bars: 1 s.e. over runs)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# -- Figure 5b-c: early indicators and factor analysis (Section 7) --
# Not part of the method: Section 7's analysis of the sweep's runs. The paper's Appendix H, which would give its
# predictors, is missing, so the predictors here are ours; each docstring names its choice.

def _ranks(x):
    """x (N,) -> (N,) ranks 0..N-1, ties sharing their mean rank."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(len(x))
    _, tie, count = np.unique(x, return_inverse=True, return_counts=True)
    return (np.bincount(tie, ranks) / count)[tie]


def spearman(a, b):
    """Spearman's ρ: Pearson's r of the ranks. a, b (N,) -> float; nan where either is constant."""
    ra, rb = _ranks(np.asarray(a, float)), _ranks(np.asarray(b, float))
    if np.ptp(ra) == 0 or np.ptp(rb) == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def r_squared(y, pred):
    """R² = 1 - Σ (y - ŷ)² / Σ (y - ȳ)²; y, pred (N,) -> float, below 0 where ŷ does worse than ȳ."""
    return float(1 - np.sum((y - pred) ** 2) / np.sum((y - np.mean(y)) ** 2))


def least_squares(X, y):
    """Ordinary least squares with an intercept: X (N, F), y (N,) -> ŷ = w[0] + X w[1:] as w (F + 1,);
    the minimum-norm w where X is rank-deficient."""
    return np.linalg.lstsq(np.c_[np.ones(len(X)), X], y, rcond=None)[0]


def seed_split_predict(X, y, seeds):
    """Leave-one-seed-out predictions: each run's ŷ comes from least_squares fitted on the runs of the other
    seeds only (fit on seeds 0-1, score seed 2, rotate). X (N, F), y (N,), seeds (N,) -> ŷ (N,)."""
    pred = np.empty(len(y))
    for s in np.unique(seeds):
        held = seeds == s
        w = least_squares(X[~held], y[~held])
        pred[held] = w[0] + X[held] @ w[1:]
    return pred


def held_out_accuracy(X, y, seeds):
    """seed_split_predict's ŷ scored on the held-out runs: (Spearman ρ(ŷ, y) per held-out seed, R² of all ŷ)."""
    pred = seed_split_predict(X, y, seeds)
    return [spearman(pred[seeds == s], y[seeds == s]) for s in np.unique(seeds)], r_squared(y, pred)


def indicator_data(results):
    """The runs as arrays, each run with a Random run of its world x behaviour (as Table 1) and the first run's
    evaluation steps. Final performance y = log of the run's Table 1 ratio (Random's mean final animate loss
    over the run's): a raw loss's scale is set by its behaviour (Random's differ 5x between them), the
    ratio compares a run with what Random reaches on the same behaviour. att[:, k] = attention differential in the k-th evaluation interval (share
    of its steps with the animate quadrant in view minus the mean share of the three others, Figure 4's
    quantity); perf[:, k] = log of the Table 1 ratio at the k-th evaluation (Random's mean animate loss at that
    step over the run's). Only the seeds that every method ran are rows, so each held-out seed holds every
    method; Random's further seeds (--random-seeds) enter its baseline only, as in Table 1.
    -> dict(steps (E,), y (N,), att (N, E), perf (N, E), seeds (N,), methods (N,))."""
    steps = results[0]["curve"][0]
    runs = [r for r in results if r["curve"][0] == steps and len(r["seen"]) >= steps[-1]]
    random = {}
    for r in _group(runs, method="random"):
        random.setdefault((r["world"], r["behavior"]), []).append(r)
    seed_sets = [{r["seed"] for r in _group(runs, method=m)} for m in dict.fromkeys(r["method"] for r in runs)]
    common = set.intersection(*seed_sets) if seed_sets else set()
    runs = [r for r in runs if (r["world"], r["behavior"]) in random and r["seed"] in common]
    bounds = [0] + list(steps)
    y, att, perf = [], [], []
    for r in runs:
        base = random[(r["world"], r["behavior"])]
        y.append(np.log(np.mean([b["final_loss"] for b in base]) / r["final_loss"]))
        perf.append(np.log(np.mean([b["curve"][1] for b in base], 0) / np.array(r["curve"][1])))  # (E,)
        seen = np.asarray(r["seen"])
        share = np.array([np.mean(seen[a:b, None] == np.arange(4), 0) for a, b in zip(bounds, bounds[1:])])  # (E, 4)
        att.append(share[:, 3] - share[:, :3].mean(1))  # (E,)
    return dict(steps=np.array(steps), y=np.array(y), att=np.array(att).reshape(len(runs), len(steps)),
                perf=np.array(perf).reshape(len(runs), len(steps)), seeds=np.array([r["seed"] for r in runs]),
                methods=np.array([r["method"] for r in runs]))


def figure5b(data):
    """Figure 5b: for each evaluation step T, ATT_T (least squares on the attention differentials of the
    intervals up to T) and PERF_T (on the log Table 1 ratios of the evaluations up to T), each scored by
    held_out_accuracy. -> [(T, (ρ per held-out seed, R²) of ATT_T, the same of PERF_T)]."""
    y, seeds = data["y"], data["seeds"]
    return [(int(T), held_out_accuracy(data["att"][:, :k + 1], y, seeds),
             held_out_accuracy(data["perf"][:, :k + 1], y, seeds)) for k, T in enumerate(data["steps"])]


def figure5c(data):
    """Figure 5c's factor diagram as in-sample R² of least squares over all runs, with attention a = the
    run's mean attention differential (over its whole run) and the curiosity signal as a one-hot of the method:
    'performance ~ attention', 'attention ~ signal', 'performance ~ signal', 'performance ~ attention + signal'
    (the last against the first: what the signal explains beyond attention). -> {fit: R²}."""
    y, a = data["y"], data["att"].mean(1)  # (N,), (N,)
    signal = (data["methods"][:, None] == np.unique(data["methods"])[1:]).astype(float)  # (N, methods - 1)
    fits = {"performance ~ attention": (a[:, None], y), "attention ~ signal": (signal, a),
            "performance ~ signal": (signal, y), "performance ~ attention + signal": (np.c_[a, signal], y)}
    out = {}
    for name, (X, target) in fits.items():
        w = least_squares(X, target)
        out[name] = r_squared(target, w[0] + X @ w[1:])
    return out


def figure5bc(results):
    """indicator_data, figure5b and figure5c of the runs; None with fewer than 2 seeds (no seed to hold out)
    or fewer than 2 methods."""
    data = indicator_data(results) if results else None
    if data is None or len(np.unique(data["seeds"])) < 2 or len(np.unique(data["methods"])) < 2:
        return None
    return dict(b=figure5b(data), c=figure5c(data), n=len(data["y"]), seeds=sorted(set(data["seeds"].tolist())))


def _mean_se(v):
    v = np.asarray(v, float)
    return float(np.mean(v)), float(np.std(v, ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("nan")


def figure5bc_markdown(bc):
    """figure5bc's numbers as Markdown: Figure 5b's accuracy per T, the T where ATT_T leads, Figure 5c's R²."""
    lines = [f"Figure 5b: early indicators of final performance (figure5bc.png), {bc['n']} runs. Target: log of the "
             "run's Table 1 ratio. ATT_T: least squares on its attention differential (animate share minus the "
             "others' mean) in each evaluation interval up to T; PERF_T: on its log Table 1 ratio at each "
             f"evaluation up to T. Fitted on all seeds but one, scored on the held-out seed, each of {bc['seeds']} "
             "held out in turn: Spearman ρ on the held-out runs (mean ± s.e. over held-out seeds) and R² of all "
             "held-out predictions. The paper's Appendix H (its predictors) is missing: these are ours.", "",
             "| T | ATT_T ρ | PERF_T ρ | ATT_T R² | PERF_T R² |", "|---|---|---|---|---|"]
    lead = []
    for T, (att_rho, att_r2), (perf_rho, perf_r2) in bc["b"]:
        (am, ase), (pm, pse) = _mean_se(att_rho), _mean_se(perf_rho)
        lines.append(f"| {T} | {am:.3f} ± {ase:.3f} | {pm:.3f} ± {pse:.3f} | {att_r2:.3f} | {perf_r2:.3f} |")
        lead += [T] if am > pm else []
    lines += ["", f"ATT_T has the higher ρ at {len(lead)} of {len(bc['b'])} T: {lead}", "",
              f"Figure 5c: factor analysis, in-sample R² over the same {bc['n']} runs (attention: the run's mean "
              "attention differential; signal: the method, one-hot)", "", "| fit | R² |", "|---|---|"]
    lines += [f"| {name} | {v:.3f} |" for name, v in bc["c"].items()]
    return "\n".join(lines) + "\n"


def plot_figure5bc(bc, path):
    """Figure 5b (held-out ρ of ATT_T and PERF_T against T, band: range over held-out seeds) beside Figure 5c
    (signal -> attention -> performance, each arrow with its R²)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, axc) = plt.subplots(1, 2, figsize=(11, 3.6), gridspec_kw=dict(width_ratios=(1.3, 1)))
    T = [row[0] for row in bc["b"]]
    for i, label in ((1, "ATT_T (attention before T)"), (2, "PERF_T (validation loss before T)")):
        rho = np.array([row[i][0] for row in bc["b"]])  # (len(T), seeds)
        line, = ax.plot(T, rho.mean(1), marker="o", ms=3, label=label)
        ax.fill_between(T, rho.min(1), rho.max(1), color=line.get_color(), alpha=0.2)
    ax.axhline(0, color="gray", lw=0.5)
    ax.set(xlabel="T (env steps)", ylabel="Spearman ρ on held-out seeds",
           title="(b) early indicators of final performance")
    ax.legend(fontsize=8, title="band: range over held-out seeds", title_fontsize=7)
    c = bc["c"]
    boxes = {"curiosity signal": (0.12, 0.7), "attention": (0.5, 0.7), "final performance": (0.88, 0.7)}
    for name, xy in boxes.items():
        axc.text(*xy, name, ha="center", va="center", fontsize=9, bbox=dict(boxstyle="round", fc="white"))
    arrow = dict(arrowstyle="->", lw=1.2)
    axc.annotate("", (0.37, 0.7), (0.25, 0.7), arrowprops=arrow)
    axc.annotate("", (0.72, 0.7), (0.6, 0.7), arrowprops=arrow)
    axc.annotate("", (0.82, 0.6), (0.18, 0.6), arrowprops=dict(arrow, ls="--", connectionstyle="arc3,rad=0.35"))
    axc.text(0.31, 0.8, f"R² {c['attention ~ signal']:.2f}", ha="center", fontsize=8)
    axc.text(0.66, 0.8, f"R² {c['performance ~ attention']:.2f}", ha="center", fontsize=8)
    axc.text(0.5, 0.36, f"signal alone: R² {c['performance ~ signal']:.2f}; attention + signal: "
             f"{c['performance ~ attention + signal']:.2f}", ha="center", fontsize=8)
    axc.set(xlim=(0, 1), ylim=(0, 1), title="(c) factor analysis (in-sample R²)")
    axc.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# -- the ablation ladder: from Algorithm 1 as printed to our defaults -----------------------------------

# Each row adds one departure to the row above; the last row is gamma_progress's default Config.
LADDER = (("printed (Algorithm 1)", gp.PRESETS["printed"]),
          ("+ one update every 4th step", dict(update_every=4)),
          ("+ reward normalisation (RMS)", dict(reward_norm=gp.Config.reward_norm)),
          ("+ per-group progress, stored credit", dict(group_rate=gp.Config.group_rate)),
          ("+ current credit on replay", dict(q_reward="current")),
          ("+ ε decay over 20% of the run", dict(eps_per_step=0.0, eps_end=gp.Config.eps_end)),
          ("+ displacement outputs", dict(absolute_pos=False)),
          ("+ 500 random steps first", dict(prefill=gp.Config.prefill)),
          ("+ bounded outputs = defaults", dict(bounded=True)))


def ladder_configs(out, behaviors, seeds, steps):
    """γ-Progress configs of every LADDER row (cumulative overrides, row i in <out>/row<i>) and Random's
    at the defaults (<out>/random), Mixture world, deterministic behaviours."""
    rows, over = [], {}
    for i, (label, change) in enumerate(LADDER):
        over = {**over, **change}
        rows.append((label, sweep_configs(os.path.join(out, f"row{i}"), ("gamma",), ("mixture",), behaviors,
                                          ("det",), seeds, steps, **over)))
    rows.append(("Random gaze (defaults)", sweep_configs(os.path.join(out, "random"), ("random",), ("mixture",),
                                                         behaviors, ("det",), seeds, steps)))
    return rows


def ladder_markdown(rows_results, behaviors):
    """One line per ladder row and behaviour: mean ± s.e. over seeds of the final animate validation loss,
    the animate/noise attention ratio and the animate share."""
    lines = ["| row | behaviour | seeds | final animate val loss | animate/noise attention | animate share |",
             "|---|---|---|---|---|---|"]
    for label, results in rows_results:
        for beh in behaviors:
            runs = _group(results, behavior=beh)
            if runs:
                lines.append(f"| {label} | {beh} | {len(runs)} | " + " | ".join(mean_se_cells(runs)) + " |")
    return "\n".join(lines) + "\n"


# -- command line: one run, compare, ladder ----------------------------------------------------------


def require_fresh(parser, configs):
    """Stop with the stale run folders named, before any run is started or aggregated."""
    stale = stale_runs(configs)
    if stale:
        names = "; ".join(f"{d} ({k})" for d, k in stale[:3]) + (f" and {len(stale) - 3} more" if len(stale) > 3 else "")
        parser.error(f"{len(stale)} run folder(s) hold a run of another config: {names}. Delete them or use "
                     f"another --out.")


def parse_sets(pairs, config_cls=Config):
    """--set KEY=VALUE ... -> {field: value}, converted to the Config field's type; ValueError if not a field."""
    fields = {f.name: f for f in dataclasses.fields(config_cls)}
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip().replace("-", "_")
        if key in SWEEP_AXES:
            raise ValueError(f"--set {pair!r}: {key} is set by the sweep itself (its own flag)")
        if not sep or key not in fields:
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE with KEY a Config field "
                             f"(e.g. group-rate=0, reward-norm=0; see python gamma_progress.py --help)")
        kind = type(fields[key].default)
        if kind is bool:
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"--set {pair!r}: {key} takes true or false")
            out[key] = value.lower() in ("true", "1")
        else:
            try:
                out[key] = kind(value)
            except ValueError:
                raise ValueError(f"--set {pair!r}: {key} takes a {kind.__name__}") from None
    return out


def compare_parser():
    p = argparse.ArgumentParser(prog="python baselines.py compare", description="The AWML comparison sweep: runs, "
                                "Tables 1-2 and Figure 5a's shares (tables.md), Figures 3-4 and 5a (figure3.png, "
                                "figure4.png, figure5a.png) in --out. Rerun the same command to go on: finished "
                                "runs are kept, a run killed part-way continues from its last checkpoint.")
    preset = p.add_mutually_exclusive_group()
    preset.add_argument("--preset", choices=tuple(SWEEP_PRESETS), help="; ".join(
        f"{k}: " + json.dumps(v) for k, v in SWEEP_PRESETS.items()))
    preset.add_argument("--quick", action="store_const", dest="preset", const="quick", help="--preset quick")
    preset.add_argument("--paper", action="store_const", dest="preset", const="paper", help="--preset paper")
    p.add_argument("--methods", nargs="+", choices=METHODS, help="methods (random is needed for the tables)")
    p.add_argument("--worlds", nargs="+", choices=tuple(envs.WORLDS), help="worlds")
    p.add_argument("--animates", nargs="+", choices=envs.ANIMATE, help="animate behaviours")
    p.add_argument("--variants", nargs="+", choices=("det", "stoch"), help="deterministic and/or stochastic behaviours "
                   "(stochastic runs live in <world>_<animate>_stoch_s<seed>)")
    p.add_argument("--seeds", type=int, help="seeds 0..N-1 per cell")
    p.add_argument("--random-seeds", type=int, help="seeds 0..N-1 per cell for Random, whose spread sets Table 2's "
                   "band (default: the preset's, at least --seeds)")
    p.add_argument("--steps", type=int, help="env steps per run")
    p.add_argument("--eval-every", type=int, default=1000, help="steps between evaluations in each run")
    p.add_argument("--workers", type=int, default=2, help="parallel worker processes")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the pool on Ray (a local instance, or the cluster at ADDRESS); needs `pip install ray`")
    p.add_argument("--out", help="sweep folder (default: runs/baselines/compare, or compare_<preset> for --preset "
                   "full and paper)")
    p.add_argument("--no-run", action="store_true", help="only aggregate the runs that have finished")
    p.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                   help="Config fields for every run of the sweep (their flags' names without --), e.g. "
                        "--set update-every=1 reward-norm=0")
    return p


def sweep_spec(p, args):
    """The sweep's axes: the preset's (quick when none is given), each replaced by its flag where given."""
    if args.preset is None and not all(getattr(args, k) for k in ("methods", "worlds", "animates", "seeds", "steps")):
        p.error("give --preset (or --quick, --paper), or all of --methods --worlds --animates --seeds --steps")
    spec = dict(SWEEP_PRESETS[args.preset or "quick"])
    spec.update({k: getattr(args, k) for k in SWEEP_FLAGS if getattr(args, k) is not None})
    if "random" not in spec["methods"]:
        p.error("the tables are ratios to Random: include 'random' in --methods")
    if args.random_seeds is None:  # the preset's Random seeds, never fewer than the other methods'
        spec["random_seeds"] = max(spec["random_seeds"], spec["seeds"]) if args.preset else spec["seeds"]
    if min(spec["seeds"], spec["random_seeds"], spec["steps"], args.workers) < 1:
        p.error("--seeds, --random-seeds, --steps and --workers must be >= 1")
    return spec


def compare_configs(p, args):
    """A compare command line's sweep folder and run configs; parser errors on bad input or stale folders."""
    try:
        sets = parse_sets(args.set)
    except ValueError as e:
        p.error(str(e))
    spec = sweep_spec(p, args)
    out = args.out or sweep_out(args.preset or "quick")
    configs = sweep_configs(out, eval_every=min(args.eval_every, spec["steps"]), **spec, **sets)
    require_fresh(p, configs)
    return out, configs


def compare_main(argv):
    p = compare_parser()
    args = p.parse_args(argv)
    out, configs = compare_configs(p, args)
    if not args.no_run:
        run_sweep(configs, args.workers, args.ray)
    results = load_results(configs)
    if not results:
        p.error(f"no finished runs under {out} to aggregate (run the sweep without --no-run first)")
    print(f"aggregating {len(results)} of {len(configs)} runs")
    shares = figure5a(results)
    md = tables_markdown(results) + ("\n" + figure5a_markdown(shares) if shares else "")
    os.makedirs(out, exist_ok=True)
    bc = figure5bc(results)  # Figure 5b-c; None without 2 seeds to split by
    if bc:
        md += "\n" + figure5bc_markdown(bc)
        plot_figure5bc(bc, os.path.join(out, "figure5bc.png"))
    with open(os.path.join(out, "tables.md"), "w") as f:
        f.write(md)
    plot_sweep(results, out)
    if shares:
        plot_figure5a(shares, os.path.join(out, "figure5a.png"))
    print(md)
    print(f"wrote {out}/tables.md, figure3.png, figure4.png" + (", figure5a.png" if shares else ""))


def ladder_main(argv):
    p = argparse.ArgumentParser(prog="python baselines.py ladder", description="The ablation ladder: γ-Progress "
                                "from Algorithm 1 as printed to the defaults, one departure per row, Random beside "
                                "it (Mixture world); writes ladder.md in --out.")
    p.add_argument("--behaviors", nargs="+", choices=envs.ANIMATE, default=["chasing", "mimicry"],
                   help="animate behaviours (deterministic)")
    p.add_argument("--seeds", type=int, default=6, help="seeds 0..N-1 per row and behaviour")
    p.add_argument("--steps", type=int, default=gp.Config.steps, help="env steps per run")
    p.add_argument("--workers", type=int, default=2, help="parallel worker processes")
    p.add_argument("--out", default="runs/baselines/ladder", help="ladder folder")
    p.add_argument("--no-run", action="store_true", help="only aggregate the runs that have finished")
    args = p.parse_args(argv)
    if args.seeds < 1 or args.steps < 1 or args.workers < 1:
        p.error("--seeds, --steps and --workers must be >= 1")
    rows = ladder_configs(args.out, args.behaviors, args.seeds, args.steps)
    configs = [c for _, cs in rows for c in cs]
    require_fresh(p, configs)
    if not args.no_run:
        run_sweep(configs, args.workers)
    md = ladder_markdown([(label, load_results(cs)) for label, cs in rows], args.behaviors)
    with open(os.path.join(args.out, "ladder.md"), "w") as f:
        f.write(md)
    print(md)
    print(f"wrote {args.out}/ladder.md")
    return md


if __name__ == "__main__":
    if sys.argv[1:2] == ["compare"]:
        compare_main(sys.argv[2:])
    elif sys.argv[1:2] == ["ladder"]:
        ladder_main(sys.argv[2:])
    else:
        cfg = gp.parse_config(sys.argv[1:], config_cls=Config, description=__doc__)
        try:
            summary = run_one(cfg)
        except FloatingPointError as e:
            raise SystemExit(f"stopped: {e}")
        gp.print_summary(summary, run_dir(cfg))

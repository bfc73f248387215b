"""Relational World Model (RWM): *Embodied Graph: a Relational World Model*, all of it in this file.
Read with the paper, in its order: Section 2 (the embodied graph), 3.1.1 (the dynamic embodied graph
constructor, Eq. 6-10), 3.1.2 (the graph-guided macro-action generator, Eq. 11), 3.1 (the high-level
world model, Eq. 2-5) and 3.2 (the low-level behaviour model).

The file follows that order: config; the graph and macro-actions (numpy only, no environment: the
block-id -> semantic class table comes in as an argument, VoxelMine's is envs.SEMANTIC, so this part
copies out alone); the high-level world model and actor on dreamer_lite's RSSM and losses; the low
levels (the paper's learned one, then our scripted PathExecutor, an upper bound); the RWMAgent on
VoxelMine; training; evaluation (Table 1: SR / SL / SVR); reporting (table, figures, probe); main.

Coordinates: Y up. The ROI grid map is a cube of S x S x S cells indexed [x, y, z] with the agent's
feet cell at its centre (c, c, c), c = S // 2; the agent is two cells tall (feet, head), as Eq. 6
assumes.

Run:  python rwm.py --task diamond --steps 30000   # learned high level, then Table 1 on the evaluation worlds
      python rwm.py --low-level learned --chooser uniform --steps 40000  # dreamer_lite as the low level
      python rwm.py --chooser greedy --steps 0       # ablation: greedy s_n choice, evaluation only
      python rwm.py table                            # Table 1 from the run folders (mean ± s.e. over seeds)
      python rwm.py figure4                          # Figure 4: SVR against training steps, from the same
      python rwm.py probe runs/rwm/<name>            # what its learned levels learned
"""
import argparse
import collections
import csv
import dataclasses
import functools
import json
import os
import sys
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tqdm

import dreamer_lite
import envs


# -- config ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class GraphConfig:
    S: int = 33                  # ROI side in cells (cubic S x S x S map, agent feet at the centre)
    T: int = 8                   # Eq. 7: dilation iterations per step
    step_moves: bool = True      # Eq. 7: also link one-block step-up/down cells (False: literal N_6)
    frontier: str = "unknown"    # Eq. 8: "unknown" (S_t next to never-seen cells) or "printed" (as printed)
    H_b: int = 8                 # horizontal sectors (by bearing around the agent)
    band_edges: tuple = (-1, 2)  # y-bands by dy = y - y_agent: below dy < -1 <= level < 2 <= above
    K: int = 3                   # Eq. 11: top-K candidates kept per type x sector
    knn_k: int = 3               # kNN edges into each object node (from its k nearest nodes)
    N_max: int = 96              # max nodes incl. the agent (nearest components kept), for padding
    alpha_fc: float = 1.0        # Eq. 11 frontier: weight of contact c_n
    alpha_fv: float = 0.5        # Eq. 11 frontier: weight of volume v_n
    alpha_fd: float = 0.1        # Eq. 11 frontier: weight of distance d_n (per cell)
    alpha_dc: float = 0.5        # Eq. 11 digband: weight of contact c_n
    alpha_dv: float = 0.5        # Eq. 11 digband: weight of volume v_n
    alpha_dd: float = 0.1        # Eq. 11 digband: weight of distance d_n (per cell)
    alpha_dy: float = 0.3        # Eq. 11 digband: weight of the downward term d_y (per cell)
    alpha_risk: float = 2.0      # risk term: weight of -exp(-d_lava / rho) (paper silent, see Eq. 11)
    risk_radius: float = 3.0     # risk term: rho, decay length in cells of the lava risk


def _arg(default, help):
    """A Config field with its --help text."""
    return dataclasses.field(default=default, metadata={"help": help})


@dataclasses.dataclass
class Config:
    """Run config of `python rwm.py` (one --flag per field; GraphConfig keeps its defaults)."""
    task: str = _arg("diamond", "VoxelMine task: stone, iron, gold or diamond (Table 1's rows)")
    chooser: str = _arg("learned", "high level: learned (world model Eq. 2-5 + actor-critic over the "
                        "candidates of 3.1.2); ablations: uniform or greedy (highest s_n, Eq. 11)")
    steps: int = _arg(30_000, "env steps of acting (and training, for --chooser learned); 0: evaluate only")
    max_steps: int = _arg(3000, "env steps per episode (the time budget of Table 1)")
    world_width: int = _arg(32, "VoxelMine world of W x 32 x W blocks (32: Table 1's; wider worlds make far "
                            "candidates cost long walks, where the high level's choice matters more)")
    seed: int = _arg(0, "seeds numpy, torch and the training episodes")
    eval_episodes: int = _arg(200, "Table 1 evaluation episodes after the run (worlds eval_seed ..); 0: none")
    eval_seed: int = _arg(envs.EVAL_WORLDS_START, "first evaluation world (>= 900,000: training worlds "
                          "are 0..899,999, 900,000.. tune, 1,000,000.. evaluate)")
    frontier: str = _arg("unknown", "Eq. 8 frontier: unknown (S_t next to never-seen cells) or printed "
                         "(N_6(solid) & S_t, as printed: all of S_t)")
    ore_reflex: bool = _arg(True, "scripted low level digs out known wanted ore within 8 cells first "
                            "(hand-written, not the paper's)")
    lava_rule: bool = _arg(True, "scripted low level never digs the floor down to the known lava level "
                           "(hand-written, not the paper's)")
    low_level: str = _arg("scripted", "low-level behaviour model (3.2): scripted (PathExecutor, a BFS walker "
                          "and digger: the upper bound of a perfect low level) or learned (4.1: dreamer_lite "
                          "on the dense observation + the macro, trained online within --steps)")
    macro_budget: int = _arg(160, "env steps a macro-action may take before it ends (both low levels)")
    ll_prefill: int = _arg(1000, "learned low level: env steps of uniform random actions before it trains")
    ll_progress: float = _arg(1.0, "learned low level's macro reward: per cell gained toward the macro's target")
    ll_bonus: float = _arg(1.0, "learned low level's macro reward: on arrival at the target")
    ll_cost: float = _arg(0.05, "learned low level's macro reward: cost per step (the only term that asks for "
                                "speed; at 0.01 a tuning pilot took 2.4-3x the scripted executor's steps per macro)")
    ll_relabel: float = _arg(0.0, "learned low level: share of replayed sequences relabelled in hindsight, a cell "
                                  "reached later becoming a frontier macro's target (not in the paper; 0: off)")
    ll_dig_work: bool = _arg(True, "learned low level's progress reward also pays for each consecutive dig "
                             "action on a dig band's target block (its hardness counted as cells still to go; "
                             "not in the paper)")
    ll_view: str = _arg("world", "learned low level's block cube: world (the env's, axes x, y, z) or ego (turned "
                        "into the agent's frame, the macro's target cell marked; ego_view, not in the paper)")
    ll_macro_scale: float = _arg(100.0, "learned low level: weight of the macro's reconstruction in its L_pred "
                                 "(Eq. 3; at 1 the latent barely keeps the macro: the voxels' loss dominates)")
    out: str = _arg("runs/rwm", "parent folder of the run folder")
    name: str = _arg("", "run folder name (default: <task>_<chooser>_s<seed>; learned low level: "
                     "<task>_<chooser>_learnedlow_s<seed>)")
    gif: bool = _arg(False, "also stitch the graph figures into graph.gif")
    resume: bool = _arg(False, "continue the run in the run folder from its checkpoint.pt (a larger --steps "
                        "goes on with a new episode where the budget cut the last one)")
    quiet: bool = _arg(False, "no progress bar")
    fig_every: int = _arg(100, "high-level steps between figures of the embodied graph G^t, "
                          "graph_XXXXX.png (0: none)")
    ckpt_every: int = _arg(10, "episodes between checkpoints (one is always written at the end)")
    gnn_units: int = _arg(32, "graph encoder (the embedding of x_t = G^t in q(z_t | h_t, x_t)): hidden units")
    embed: int = _arg(64, "graph encoder: size of the embedding of G^t")
    deter: int = _arg(64, "RSSM (Eq. 2): size of the deterministic state h_t")
    groups: int = _arg(8, "RSSM: categorical groups of the stochastic state z_t")
    classes: int = _arg(8, "RSSM: classes per group of z_t")
    units: int = _arg(64, "hidden units of the heads (Eq. 3), actor and critic")
    batch_size: int = _arg(8, "high-level sequences per world-model update")
    seq_len: int = _arg(16, "high-level steps (macro-actions) per replayed sequence")
    horizon: int = _arg(8, "imagination horizon of the actor-critic, in macro-actions")
    imag_starts: int = _arg(32, "posterior states of each batch that imagination starts from")
    prefill: int = _arg(64, "high-level steps collected before the first update")
    train_every: int = _arg(2, "high-level steps per update once prefilled")
    entropy: float = _arg(3e-3, "actor entropy scale eta")
    ac_lr: float = _arg(1e-4, "actor and critic Adam learning rate")


# == embodied graph and macro-actions (Sections 2, 3.1.1-3.1.2, Eq. 6-11): numpy only ============
# Semantic classes of Section 3.1.1 (b^air, b^liq, b^dig, b^unb) plus "unknown". A table
# semantic_of_id[block_id] -> class must use this order (VoxelMine's envs.SEMANTIC does).
SEM_AIR, SEM_LIQUID, SEM_DIGGABLE, SEM_UNBREAKABLE, SEM_UNKNOWN = range(5)
AGENT, FRONTIER, DIGBAND = 0, 1, 2                  # node types
FRONTIERS = ("unknown", "printed")                   # GraphConfig.frontier: readings of Eq. 8
BANDS = ("below", "level", "above")                  # y-bands of a node, by index
NODE_FEATURES = ("is_agent", "is_frontier", "is_digband", "log1p_area", "contact",
                 "dx", "dz", "dist", "dy")           # Eq. 10 (+ dy, see _node_features)
EDGE_FEATURES = ("is_star", "is_knn", "dist")
MACRO_ATTRS = NODE_FEATURES + ("below", "level", "above", "v", "risk", "score")
H4 = ((1, 0), (-1, 0), (0, 1), (0, -1))            # horizontal (dx, dz) moves


# -- grid operators (numpy slicing, no loops over cells) -------------------------------------------
@functools.lru_cache(maxsize=4096)
def _slices(shape, d):
    """Destination and source slices so that out[dst] = a[src] means out[i] = a[i - d].
    shape, d: tuples of ints."""
    d = [min(max(k, -n), n) for n, k in zip(shape, d)]
    dst = tuple(slice(max(k, 0), n + min(k, 0)) for n, k in zip(shape, d))
    src = tuple(slice(max(-k, 0), n - max(k, 0)) for n, k in zip(shape, d))
    return dst, src


def shift(a, d, fill):
    """a moved by offset d (out[i] = a[i - d]); cells moved in from outside get fill. Same shape."""
    out = np.full_like(a, fill)
    dst, src = _slices(a.shape, tuple(int(k) for k in d))
    out[dst] = a[src]
    return out


def _or_shifted(out, a, d):
    """In place: out[i] |= a[i - d] wherever i - d lies inside the grid. d: tuple of ints."""
    dst, src = _slices(a.shape, d)
    out[dst] |= a[src]


def n6(a):
    """N_6 of Eq. 7-9: a (S, S, S) bool dilated by the 6-neighbourhood (a itself included)."""
    out = a.copy()
    for axis in range(3):
        for k in (1, -1):
            _or_shifted(out, a, tuple(k if i == axis else 0 for i in range(3)))
    return out


def face_count(other, outside):
    """(S, S, S) int8: how many of each cell's 6 faces touch `other` (cells beyond the grid count as
    `outside`, a bool)."""
    p = np.pad(other, 1, constant_values=outside).astype(np.int8)
    return (p[:-2, 1:-1, 1:-1] + p[2:, 1:-1, 1:-1] + p[1:-1, :-2, 1:-1] + p[1:-1, 2:, 1:-1]
            + p[1:-1, 1:-1, :-2] + p[1:-1, 1:-1, 2:])


# -- ROI grid map fusion (3.1.1) -------------------------------------------------------------------
class RoiMap:
    """ROI grid map M of Section 3.1.1: block ids of an S x S x S cube centred on the agent.

    grid (S, S, S) uint8 is indexed [x, y, z] (Y up); ROI cell i is world cell i + origin, with
    origin = agent_pos - c. semantic_of_id (num_ids,) int maps block id -> SEM_* class; the id whose
    class is SEM_UNKNOWN fills cells never seen.
    """

    def __init__(self, S, semantic_of_id):
        self.S, self.c = int(S), int(S) // 2
        self.semantic_of_id = np.asarray(semantic_of_id)
        unknown = np.flatnonzero(self.semantic_of_id == SEM_UNKNOWN)
        if len(unknown) == 0:
            raise ValueError("semantic_of_id has no block id of class SEM_UNKNOWN (4)")
        self.unknown_id = int(unknown[0])
        self.reset()

    def reset(self):
        """Forget everything: all cells UNKNOWN, no agent position yet."""
        self.grid = np.full((self.S,) * 3, self.unknown_id, np.uint8)  # (S, S, S)
        self.agent_pos = None

    @property
    def origin(self):
        """(3,) int64: world coordinates of ROI cell (0, 0, 0)."""
        return self.agent_pos - self.c

    def update(self, local_cube, agent_pos):
        """Re-centre on agent_pos, then fuse one observation.

        local_cube (n, n, n) block ids, world-aligned, agent feet at its centre (n odd, n <= S);
        agent_pos (3,) int world feet cell. Known blocks overwrite the map, UNKNOWN keeps memory.
        Returns the re-centring offset delta (3,) int (new agent_pos - old), so that arrays kept in
        the ROI frame can follow with shift(a, -delta, fill).
        """
        cube = np.asarray(local_cube)
        r = cube.shape[0] // 2
        if cube.shape != (2 * r + 1,) * 3 or 2 * r + 1 > self.S:
            raise ValueError(f"local_cube must be an odd cube of side <= S={self.S}, got {cube.shape}")
        agent_pos = np.asarray(agent_pos, np.int64).reshape(3)
        delta = np.zeros(3, np.int64) if self.agent_pos is None else agent_pos - self.agent_pos
        if delta.any():  # re-centre: cells that stay inside keep their memory
            self.grid = shift(self.grid, -delta, self.unknown_id)
        self.agent_pos = agent_pos
        view = self.grid[self.c - r:self.c + r + 1, self.c - r:self.c + r + 1, self.c - r:self.c + r + 1]
        known = self.semantic_of_id[cube] != SEM_UNKNOWN  # (n, n, n) bool
        view[known] = cube[known]
        return delta


# -- semantic masks and regions (Eq. 6-9) ----------------------------------------------------------
def semantic_masks(grid, semantic_of_id):
    """Section 3.1.1 masks of a block-id grid (S, S, S): dict of (S, S, S) bool arrays
    air, liq, dig, unb, unknown and solid = dig | unb."""
    sem = np.asarray(semantic_of_id)[grid]
    m = {"air": sem == SEM_AIR, "liq": sem == SEM_LIQUID, "dig": sem == SEM_DIGGABLE,
         "unb": sem == SEM_UNBREAKABLE, "unknown": sem == SEM_UNKNOWN}
    m["solid"] = m["dig"] | m["unb"]  # b^solid = b^dig v b^unb
    return m


def walkable(air, solid):
    """Eq. 6: r^walk[x,y,z] = air[x,y,z] & air[x,y+1,z] & solid[x,y-1,z]. (S, S, S) bool in, out.
    Cells beyond the grid count as neither air nor solid."""
    return air & shift(air, (0, -1, 0), False) & shift(solid, (0, 1, 0), False)


def reachable(seed, walk, air, T, step_moves=True):
    """Eq. 7: S_t = T-iteration dilation of the seed inside the walkable region.

    seed, walk, air (S, S, S) bool. Each iteration adds the walkable cells that are a move away
    from S: the 6-neighbours N_6(S) (as Eq. 7), plus, if step_moves, the one-block step up/down
    onto a horizontal neighbour, which needs head room above the lower cell (air at y + 2).
    Returns S_t (S, S, S) bool; it equals the BFS closure of the seed when every walkable cell of
    the seed's component is at most T moves away.
    """
    # paper silent: under Eq. 6 N_6 alone never links two floor levels (a 2-tall agent's vertical
    # neighbour is never walkable), so one-block steps, the moves VoxelMine's agent makes, are added.
    clear = walk & shift(air, (0, -2, 0), False)  # (S, S, S): lower end of a step, head room above
    S = seed.copy()
    for _ in range(int(T)):
        grow = n6(S)  # Eq. 7: N_6(S)
        if step_moves:
            down = np.zeros_like(S)
            for dx, dz in H4:
                _or_shifted(grow, S & clear, (dx, 1, dz))   # step up from a clear cell of S
                _or_shifted(down, S, (-dx, -1, -dz))        # step down onto a clear cell
            grow |= down & clear
        new = S | (walk & grow)  # Eq. 7: S v (r^walk & N(S))
        if np.array_equal(new, S):  # converged early: the remaining iterations change nothing
            break
        S = new
    return S


def connected_to(S_t, air, cell, step_moves=True):
    """The part of S_t (S, S, S) bool that walk moves (Eq. 7's, inside S_t) link to `cell`, which
    must lie in S_t: the closure of reachable() seeded there, computed on S_t's bounding box."""
    cells = np.argwhere(S_t)                  # (n, 3)
    lo, hi = cells.min(0), cells.max(0) + (1, 3, 1)  # + head room above the top cells (air at y + 2)
    box = tuple(slice(l, h) for l, h in zip(lo, hi))
    seed = np.zeros(S_t[box].shape, bool)
    seed[tuple(np.asarray(cell) - lo)] = True
    out = np.zeros_like(S_t)
    out[box] = reachable(seed, S_t[box], air[box], S_t.size, step_moves)
    return out


def frontier_mask(solid, S_t):
    """Eq. 8 as printed: frontier = N_6(b^unb v b^dig) & S_t. (S, S, S) bool in, out.
    The paper writes S_0 in Eq. 8-9; we read it as the current reachable region S_t of Eq. 7.
    Degenerate: under Eq. 6 every walkable cell touches its floor, so this is all of S_t."""
    return n6(solid) & S_t


def frontier_unknown_mask(unknown, S_t):
    """Eq. 8 as a reimplementation reads it: frontier = N_6(b^unknown) & S_t, the reachable cells
    next to a cell never observed. (S, S, S) bool in, out."""
    # the printed N_6(solid) holds for every walkable cell; "frontier" in Section 3.1.1 is the
    # boundary between explored and unexplored space, which the unknown mask marks
    return n6(unknown) & S_t


def digband_mask(S_t, dig):
    """Eq. 9: digband = N_6(S_t) & b^dig. (S, S, S) bool in, out."""
    return n6(S_t) & dig


# -- y-bands, sectors, connected components (3.1.1) ------------------------------------------------
def band_of_dy(dy, band_edges):
    """y-band of each offset dy (int array): 0 below, 1 level, 2 above (edges as in GraphConfig)."""
    return np.searchsorted(np.asarray(band_edges), dy, side="right")


def sector_map(S, H_b):
    """(S, S) int: horizontal sector 0..H_b-1 of each (x, z) column by bearing atan2(dz, dx) around
    the centre column; the centre column itself gets the sector of bearing 0 (paper silent)."""
    d = np.arange(S) - S // 2
    theta = np.arctan2(d[None, :], d[:, None])  # [x, z]
    return (np.floor((theta + np.pi) / (2 * np.pi / H_b)).astype(np.int64)) % H_b


_OFFSETS_3x3 = [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)]


def connected_components(mask, group=None):
    """2-D connected components by iterated 3x3 max-propagation of labels.

    mask (..., H, W) bool: independent 2-D maps (leading dims are a batch). group (H, W) int or
    None: cells link only to 3x3 neighbours of the same group (sectors). Returns (labels, n):
    labels (..., H, W) int64, 0 off the mask, 1..n per component (8-connected), numbered in
    raster order of each component's last cell.
    """
    m = mask.reshape(-1, *mask.shape[-2:])  # (B, H, W)
    B, H, W = m.shape
    g = np.zeros((H, W), np.int64) if group is None else group
    gp = np.pad(g, 1, constant_values=-1)
    same = [gp[1 + i:1 + i + H, 1 + j:1 + j + W] == g for i, j in _OFFSETS_3x3]  # (H, W) bool each:
    # neighbour (x+i, z+j) exists and is in the same group
    lab = np.where(m, np.arange(1, m.size + 1).reshape(m.shape), 0)  # unique start labels
    while True:
        p = np.pad(lab, ((0, 0), (1, 1), (1, 1)))
        new = lab.copy()
        for (i, j), ok in zip(_OFFSETS_3x3, same):
            np.maximum(new, p[:, 1 + i:1 + i + H, 1 + j:1 + j + W] * ok, out=new)  # 3x3 max-propagation
        new *= m
        # pointer jumping (same fixpoint, fewer iterations): label l started at flat cell l - 1,
        # which lies in the same component and by now holds a label >= l
        new = np.where(m, np.maximum(new, new.ravel()[new - 1]), 0)
        if np.array_equal(new, lab):
            break
        lab = new
    uniq, inv = np.unique(lab, return_inverse=True)
    if uniq[0] != 0:  # no background cell: shift so that components start at 1
        inv = inv + 1
    n = len(uniq) - (uniq[0] == 0)
    return inv.reshape(mask.shape).astype(np.int64), int(n)


# -- embodied graph (Section 2, Eq. 10) -------------------------------------------------------------
@dataclasses.dataclass
class EmbodiedGraph:
    """Padded embodied graph G^t (Section 2): node 0 is the agent, nodes 1.. are frontier/digband
    components, padding after them. N = N_max, E = (N_max - 1) * (1 + knn_k). Coordinates in
    cells; offsets relative to the agent's feet cell; world cells absolute."""
    node_feat: np.ndarray   # (N, 9) float32, Eq. 10 features, columns NODE_FEATURES
    node_mask: np.ndarray   # (N,) bool
    node_type: np.ndarray   # (N,) int64: AGENT, FRONTIER, DIGBAND; -1 padding
    band: np.ndarray        # (N,) int64: 0 below, 1 level, 2 above (-1 agent/padding)
    sector: np.ndarray      # (N,) int64: 0..H_b-1 (-1 agent/padding)
    area: np.ndarray        # (N,) float32: A_L, cells of the y-compressed 2-D component
    volume: np.ndarray      # (N,) float32: V_n, 3-D cells of the component
    contact: np.ndarray     # (N,) float32: C_L, faces touching the unexplored (frontier) or S_t (digband)
    centroid: np.ndarray    # (N, 3) float32: (x_bar, y_bar, z_bar) - agent feet
    dist: np.ndarray        # (N,) float32: d_L, |centroid|
    target: np.ndarray      # (N, 3) int64: world cell of the component nearest its centroid
    lava_dist: np.ndarray   # (N,) float32: distance target -> nearest known hazard cell (inf: none)
    edge_index: np.ndarray  # (E, 2) int64: (src, dst) node indices; padding (0, 0)
    edge_feat: np.ndarray   # (E, 3) float32, columns EDGE_FEATURES
    edge_mask: np.ndarray   # (E,) bool


def graph_nodes(frontier, digband, S_t, unexplored, hazard, cfg):
    """Components of 3.1.1 and their attributes (Eq. 10).

    frontier, digband, S_t, unexplored, hazard (S, S, S) bool in the ROI frame, agent feet at the
    centre. Each mask is split into the three y-bands, compressed along y (any cell in the band)
    and labelled per sector by connected_components. Returns a dict of per-component arrays (n,):
    type, band, sector, area, volume, contact, centroid (n, 3) relative to the agent, dist,
    target (n, 3) ROI cell, lava_dist.
    """
    S, c = frontier.shape[0], frontier.shape[0] // 2
    band_y = band_of_dy(np.arange(S) - c, cfg.band_edges)  # (S,)
    sectors = sector_map(S, cfg.H_b)                         # (S, S)
    masks = (frontier, digband)
    # compression along y: (2 types, 3 bands, S, S)
    proj = np.stack([np.stack([mk[:, band_y == b, :].any(axis=1) for b in range(3)]) for mk in masks])
    lab, n = connected_components(proj, group=sectors)
    t2, b2, x2, z2 = np.nonzero(lab)                          # 2-D component cells
    k2 = lab[t2, b2, x2, z2] - 1
    area = np.bincount(k2, minlength=n).astype(np.float64)
    ctype, cband, csector = np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64)
    ctype[k2], cband[k2], csector[k2] = t2 + 1, b2, sectors[x2, z2]
    # 3-D cells of each component; C_L: frontier faces on UNKNOWN/outside, digband faces on S_t
    # departure: 3.1.2 defines "contact length c_n with the S_t" for every node; a frontier lies
    # inside S_t (Eq. 8), so ours counts its faces on the unexplored, its exploration gain, instead
    # (dig bands keep the paper's contact with S_t)
    contacts = (face_count(unexplored, True), face_count(S_t, False))
    cells, k3, w = [], [], []
    for t in range(2):
        xs, ys, zs = np.nonzero(masks[t])
        cells.append(np.stack([xs, ys, zs], 1))
        k3.append(lab[t, band_y[ys], xs, zs] - 1)
        w.append(contacts[t][xs, ys, zs])
    cells, k3, w = np.concatenate(cells), np.concatenate(k3), np.concatenate(w)  # (m, 3), (m,), (m,)
    volume = np.bincount(k3, minlength=n).astype(np.float64)
    contact = np.bincount(k3, w, minlength=n)
    cen = np.stack([np.bincount(k2, x2, minlength=n) / np.maximum(area, 1),
                    np.bincount(k3, cells[:, 1], minlength=n) / np.maximum(volume, 1),
                    np.bincount(k2, z2, minlength=n) / np.maximum(area, 1)], 1) - c  # (n, 3)
    # target: the component's 3-D cell nearest its centroid (paper silent: a cell to walk/dig to)
    d2 = ((cells - c - cen[k3]) ** 2).sum(1)
    order = np.lexsort((d2, k3))  # cells sorted by component, nearest its centroid first
    first = order[np.r_[True, k3[order][1:] != k3[order][:-1]]] if len(order) else order
    target = np.zeros((n, 3), np.int64)
    target[k3[first]] = cells[first]
    lava = np.argwhere(hazard)  # (L, 3): known hazard cells inside the ROI
    lava_dist = np.full(n, np.inf)
    if len(lava) and n:
        lava_dist = np.sqrt(((target[:, None, :] - lava[None]) ** 2).sum(-1)).min(1)
    return {"type": ctype, "band": cband, "sector": csector, "area": area, "volume": volume,
            "contact": contact, "centroid": cen, "dist": np.sqrt((cen ** 2).sum(1)),
            "target": target, "lava_dist": lava_dist}


def _node_features(nodes):
    """Eq. 10: h_L = [type, log(1 + A_L), C_L, (x_bar_L, z_bar_L), d_L], one row per node, plus dy
    (paper silent: y-compression drops height, so y_bar - y_agent is appended; it tells the bands
    apart). nodes: dict of (N,) arrays incl. the agent row. Returns (N, 9) float32."""
    onehot = np.eye(3)[nodes["type"]]
    cen = nodes["centroid"]
    return np.concatenate([onehot, np.log1p(nodes["area"])[:, None], nodes["contact"][:, None],
                           cen[:, [0, 2]], nodes["dist"][:, None], cen[:, [1]]], 1).astype(np.float32)


def assemble_graph(nodes, origin, cfg):
    """Embodied graph of Section 2 from the component table of graph_nodes.

    Keeps the N_max - 1 nearest components (paper silent on a cap), adds the agent as node 0, star
    edges agent -> node and kNN edges (each node's knn_k nearest other nodes by centroid -> node),
    edge features (type one-hot, distance), and pads everything. nodes: graph_nodes' dict of (n,)
    and (n, 3) arrays; origin (3,) int: world cell of ROI cell (0, 0, 0); cfg: GraphConfig (S, N_max,
    knn_k). Returns an EmbodiedGraph of N = N_max nodes and E = (N_max - 1) * (1 + knn_k) edges.
    """
    N, k = cfg.N_max, cfg.knn_k
    keep = np.argsort(nodes["dist"], kind="stable")[:N - 1]
    n = len(keep)
    agent = {"type": [AGENT], "band": [-1], "sector": [-1], "area": [0.0], "volume": [0.0],
             "contact": [0.0], "centroid": np.zeros((1, 3)), "dist": [0.0],
             "target": np.full((1, 3), cfg.S // 2), "lava_dist": [np.inf]}  # agent: its feet cell
    rows = {key: np.concatenate([np.asarray(agent[key]), v[keep]]) for key, v in nodes.items()}
    rows["target"] = rows["target"] + np.asarray(origin)  # ROI cell -> world cell
    rows["type"] = rows["type"].astype(np.int64)
    feat = _node_features(rows)

    def pad(a, fill):
        out = np.full((N,) + a.shape[1:], fill, dtype=a.dtype)
        out[:n + 1] = a
        return out

    # star edges agent -> node (Section 2, "from S_0 to each node") and kNN edges among the nodes
    src = [np.zeros(n, np.int64)]
    dst = [np.arange(1, n + 1)]
    efeat = [np.stack([np.ones(n), np.zeros(n), rows["dist"][1:]], 1)]
    kk = min(k, n - 1)
    if kk > 0:
        cen = rows["centroid"][1:]
        dmat = np.sqrt(((cen[:, None] - cen[None]) ** 2).sum(-1))
        np.fill_diagonal(dmat, np.inf)
        nbr = np.argsort(dmat, axis=1, kind="stable")[:, :kk]  # (n, kk)
        src.append(nbr.ravel() + 1)
        dst.append(np.repeat(np.arange(1, n + 1), kk))
        efeat.append(np.stack([np.zeros(n * kk), np.ones(n * kk),
                               np.take_along_axis(dmat, nbr, 1).ravel()], 1))
    src, dst, efeat = np.concatenate(src), np.concatenate(dst), np.concatenate(efeat)
    E, e = (N - 1) * (1 + k), len(src)
    edge_index, edge_feat = np.zeros((E, 2), np.int64), np.zeros((E, 3), np.float32)
    edge_index[:e, 0], edge_index[:e, 1], edge_feat[:e] = src, dst, efeat
    dtype = {"type": np.int64, "band": np.int64, "sector": np.int64, "target": np.int64}
    fill = {"type": -1, "band": -1, "sector": -1, "lava_dist": np.inf}
    cols = {key: pad(v.astype(dtype.get(key, np.float32)), fill.get(key, 0)) for key, v in rows.items()}
    cols["node_type"] = cols.pop("type")
    return EmbodiedGraph(node_feat=pad(feat, 0.0), node_mask=pad(np.ones(n + 1, bool), False),
                         edge_index=edge_index, edge_feat=edge_feat, edge_mask=np.arange(E) < e, **cols)


class EmbodiedGraphConstructor:
    """Dynamic embodied graph constructor (Section 3.1.1): history fusion + rule-based graph.

    cfg: GraphConfig; semantic_of_id (num_ids,) int: block id -> SEM_* class; hazard_ids: block ids
    that count as lava for the risk term. fuse(local_cube, agent_pos) fuses one observation (every
    step), graph() builds the EmbodiedGraph, update() does both; the last masks (S, S, S) bool stay
    readable as attributes: masks, walk, reachable (S_t), hazard, and after graph() frontier, digband.
    """

    def __init__(self, cfg, semantic_of_id, hazard_ids=()):
        if cfg.frontier not in FRONTIERS:
            raise ValueError(f"unknown frontier rule {cfg.frontier!r}; allowed: {', '.join(FRONTIERS)}")
        self.cfg = cfg
        self.roi = RoiMap(cfg.S, semantic_of_id)
        self.is_hazard = np.isin(np.arange(len(self.roi.semantic_of_id)), hazard_ids)  # (num_ids,)
        self.reset()

    def reset(self):
        """New episode: empty map, empty reachable region."""
        self.roi.reset()
        self.reachable = np.zeros((self.cfg.S,) * 3, bool)
        self.split = False  # S_t may have come apart since the last graph() (see graph)

    def fuse(self, local_cube, agent_pos):
        """History fusion, every step: fuse local_cube (n, n, n) block ids around agent_pos (3,)
        world feet cell into the ROI map and grow S_t (Eq. 6-7). Cheap; graph() builds G^t."""
        cfg, c = self.cfg, self.cfg.S // 2
        delta = self.roi.update(local_cube, agent_pos)
        prev = shift(self.reachable, -delta, False)  # S_{t-1} in the re-centred frame
        m = self.masks = semantic_masks(self.roi.grid, self.roi.semantic_of_id)
        self.walk = walkable(m["air"], m["solid"])                          # Eq. 6
        # Eq. 7 starts from S_{t-1}; paper silent: cells that stopped being walkable drop out
        seed = prev & self.walk
        # only a move out of S_{t-1} (a fall, a pillar, a dug floor) or a lost cell can split S_t
        self.split |= bool(not prev[c, c, c] or (prev & ~self.walk).any())
        seed[c, c, c] = True  # the agent's own cell
        self.reachable = reachable(seed, self.walk, m["air"], cfg.T, cfg.step_moves)  # Eq. 7
        self.hazard = self.is_hazard[self.roi.grid]

    def graph(self):
        """Rule-based graph construction on the fused map: frontier, dig band, nodes -> G^t."""
        m, c = self.masks, self.cfg.S // 2
        # paper silent: Eq. 7's memory of S_{t-1} keeps regions the agent has left for good (it fell
        # or climbed away); only the part of S_t connected to the agent is reachable now
        if self.split:
            self.reachable = connected_to(self.reachable, m["air"], (c, c, c), self.cfg.step_moves)
            self.split = False
        if self.cfg.frontier == "printed":
            self.frontier = frontier_mask(m["solid"], self.reachable)       # Eq. 8 as printed
        else:
            self.frontier = frontier_unknown_mask(m["unknown"], self.reachable)  # Eq. 8, unknown reading
        self.digband = digband_mask(self.reachable, m["dig"])               # Eq. 9
        nodes = graph_nodes(self.frontier, self.digband, self.reachable, m["unknown"],
                            self.hazard, self.cfg)                          # Eq. 10
        return assemble_graph(nodes, self.roi.origin, self.cfg)

    def update(self, local_cube, agent_pos):
        """fuse() then graph(): returns G^t."""
        self.fuse(local_cube, agent_pos)
        return self.graph()


# -- graph-guided macro-action generator (3.1.2, Eq. 11) --------------------------------------------
def availability_score(node_type, c, v, d, dy_down, lava_dist, cfg):
    """Eq. 11 availability s_n plus a lava-risk term. All (N,) arrays: node_type (FRONTIER/DIGBAND),
    contact c_n, volume v_n, distance d_n, downward depth d_y (>= 0), distance to known lava.
    Returns s_n (N,) float64 (other node types get -inf)."""
    s_f = cfg.alpha_fc * c + cfg.alpha_fv * v - cfg.alpha_fd * d                         # Eq. 11, frontier
    s_d = cfg.alpha_dc * c + cfg.alpha_dv * v - cfg.alpha_dd * d + cfg.alpha_dy * dy_down  # Eq. 11, digband
    s = np.where(node_type == FRONTIER, s_f, np.where(node_type == DIGBAND, s_d, -np.inf))
    # paper silent (the abstract's "potential risks"): s_n -= alpha_risk * exp(-d_lava / rho)
    return s - cfg.alpha_risk * np.exp(-np.asarray(lava_dist, np.float64) / cfg.risk_radius)


@dataclasses.dataclass
class MacroActions:
    """Candidate macro-actions of 3.1.2 in M = 2 * H_b * K fixed slots: slot (type, sector, rank)
    is at index ((type - 1) * H_b + sector) * K + rank, rank 0 the best s_n of that type x sector."""
    valid: np.ndarray   # (M,) bool
    node: np.ndarray    # (M,) int64: node index in the EmbodiedGraph (-1 padding)
    type: np.ndarray    # (M,) int64: FRONTIER or DIGBAND (-1 padding)
    sector: np.ndarray  # (M,) int64
    band: np.ndarray    # (M,) int64: 0 below, 1 level, 2 above (-1 padding)
    target: np.ndarray  # (M, 3) int64: world cell to walk to (frontier) or dig into (digband)
    score: np.ndarray   # (M,) float32: s_n (-inf padding)
    attrs: np.ndarray   # (M, 15) float32: columns MACRO_ATTRS (zeros for padding)


def generate_macro_actions(graph, cfg):
    """Graph-guided macro-action generator (3.1.2): score every object node by Eq. 11 and keep the
    top-K per type x sector (bands share a sector, as the paper bins by sector only).

    graph: EmbodiedGraph; cfg: GraphConfig (alpha_*, risk, H_b, K). Returns MacroActions of
    M = 2 * H_b * K slots: (M,) arrays, target (M, 3), attrs (M, 15).
    """
    H_b, K = cfg.H_b, cfg.K
    c = np.log1p(graph.contact)  # paper silent on scaling: log counts, like Eq. 10's log(1 + A)
    v = np.log1p(graph.volume)
    dy_down = np.maximum(0.0, -graph.centroid[:, 1])  # d_y: depth of the node below the agent's feet
    s = availability_score(graph.node_type, c, v, graph.dist, dy_down, graph.lava_dist, cfg)
    idx = np.flatnonzero(graph.node_mask & (graph.node_type > AGENT))
    group = (graph.node_type[idx] - 1) * H_b + graph.sector[idx]
    order = np.lexsort((-s[idx], group))        # by group, best score first
    idx, group = idx[order], group[order]
    first = np.searchsorted(group, group)      # index of each group's first entry
    rank = np.arange(len(idx)) - first
    idx, slot = idx[rank < K], (group * K + rank)[rank < K]
    M = 2 * H_b * K
    node = np.full(M, -1, np.int64)
    node[slot] = idx
    valid = node >= 0
    risk = np.exp(-graph.lava_dist.astype(np.float64) / cfg.risk_radius)
    band1h = np.eye(3)[np.clip(graph.band, 0, 2)]  # (N, 3); agent/padding rows are never taken
    attrs = np.concatenate([graph.node_feat, band1h, v[:, None], risk[:, None],
                            np.where(np.isfinite(s), s, 0.0)[:, None]], 1)  # (N, 15)

    def take(a, fill):
        out = np.full((M,) + a.shape[1:], fill, dtype=a.dtype)
        out[valid] = a[node[valid]]
        return out

    return MacroActions(valid=valid, node=node, type=take(graph.node_type, -1),
                        sector=take(graph.sector, -1), band=take(graph.band, -1),
                        target=take(graph.target, 0), score=take(s.astype(np.float32), -np.inf),
                        attrs=take(attrs.astype(np.float32), 0.0))


@dataclasses.dataclass(frozen=True)
class Macro:
    """One macro-action handed to the low level (3.1.2: an interaction agent -> node)."""
    type: int       # FRONTIER (walk to it), DIGBAND (dig into it) or ORE (dig it out, executor-made)
    target: tuple   # (x, y, z) world cell: walkable cell (frontier) or diggable block (digband, ore)
    band: int       # 0 below, 1 level, 2 above: the dig direction of a digband macro


ORE = 3  # macro type the executor makes itself for a visible ore (not a graph node type)


def macro_of(macros, slot):
    """Macro of one slot of a MacroActions."""
    return Macro(int(macros.type[slot]), tuple(int(v) for v in macros.target[slot]),
                 int(macros.band[slot]))


# == high-level world model (Section 3.1, Eq. 2-5) and its actor (3.1.2) ========================
# -- graph metrics: the L_graph targets of Eq. 3 ------------------------------------------------------
GRAPH_METRICS = ("frontier_below", "frontier_level", "frontier_above", "digband_below", "digband_level",
                 "digband_above", "valid_frac", "score_mean", "score_max", "lava_known",
                 "lava_near", "reachable", "depth", "health")


def graph_metrics(graph, macros, n_lava, n_reach, depth, health):
    """Eq. 3 L_graph targets (paper: "several metrics to describe the graph"; ours below).

    graph: EmbodiedGraph; macros: MacroActions; n_lava: known lava cells in the ROI; n_reach: |S_t|;
    depth: agent feet y / world height; health: in [0, 1]. Returns (14,) float32, columns
    GRAPH_METRICS: log1p node counts per type x band, fraction of valid slots, mean and max s_n of
    the valid slots, log1p known lava, exp(-nearest node's lava distance / 3), log1p |S_t|, depth,
    health."""
    counts = np.zeros((2, 3))
    ok = graph.node_mask & (graph.node_type > AGENT)
    np.add.at(counts, (graph.node_type[ok] - 1, graph.band[ok]), 1)
    s = macros.score[macros.valid]
    lava_near = np.exp(-np.min(graph.lava_dist[ok], initial=np.inf) / 3.0)
    return np.concatenate([np.log1p(counts).ravel(), [macros.valid.mean(),
                           s.mean() if len(s) else 0.0, s.max() if len(s) else 0.0, np.log1p(n_lava),
                           lava_near, np.log1p(n_reach), depth, health]]).astype(np.float32)


# fixed settings of the high level (DreamerV3's where the paper is silent)
GNN_ROUNDS, LAYERS = 2, 2   # message-passing rounds of the graph encoder; hidden layers of heads, actor, critic
FREE_NATS = 1.0             # Eq. 4-5: free bits, max(1, KL)
BETAS = (1.0, 0.5, 0.1)     # Eq. 2: beta_pred, beta_dyn, beta_rep
GAMMA = 0.99                # discount per macro-action (paper silent; macro steps are long)
LAMBDA = 0.95               # lambda of the lambda-returns
WM_LR = 3e-4                # world-model Adam learning rate
REPLAY_SIZE = 5000          # replay capacity in high-level steps


# -- graph encoder, heads, actor -------------------------------------------------------------------
GRAPH_KEYS = ("node_feat", "node_mask", "edge_index", "edge_feat", "edge_mask")
A_DIM = len(MACRO_ATTRS)  # a high-level action is fed to the RSSM as its candidate's attributes


def graph_obs(graph, macros, valid, metrics):
    """One high-level observation x_t as numpy arrays: the graph tensors (GRAPH_KEYS), the
    candidates (attrs (M, 15), valid (M,)) and the L_graph targets (metrics (14,))."""
    return {**{k: getattr(graph, k) for k in GRAPH_KEYS}, "attrs": macros.attrs, "valid": valid,
            "metrics": metrics}


class GraphEncoder(nn.Module):
    """Message passing over the embodied graph (Section 2), then masked mean/max pooling: the
    observation embedding of the RSSM posterior q(z_t | h_t, x_t) (Eq. 4-5).

    forward(obs): obs dict with node_feat (..., N, 9), node_mask (..., N), edge_index (..., E, 2)
    (src, dst), edge_feat (..., E, 3), edge_mask (..., E) -> (..., embed_dim). Each round: messages
    m_e = MLP([h_src, h_dst, e]) on unmasked edges, summed into dst, h <- h + MLP([h, sum]).
    Invariant to node order and padding; masked nodes and edges have no influence."""

    def __init__(self, units=32, rounds=2, embed_dim=64):
        super().__init__()
        self.embed_dim = embed_dim
        self.node_in = dreamer_lite.mlp(len(NODE_FEATURES), units, units, 1)
        e_in = 2 * units + len(EDGE_FEATURES)
        self.msg = nn.ModuleList(dreamer_lite.mlp(e_in, units, units, 1) for _ in range(rounds))
        self.upd = nn.ModuleList(dreamer_lite.mlp(2 * units, units, units, 1) for _ in range(rounds))
        self.out = dreamer_lite.mlp(2 * units, embed_dim, units, 1)

    def forward(self, obs):
        nf = obs["node_feat"]
        lead, (N, _), E = nf.shape[:-2], nf.shape[-2:], obs["edge_index"].shape[-2]
        m = obs["node_mask"].reshape(-1, N, 1).float()                     # (B, N, 1)
        em = obs["edge_mask"].reshape(-1, E, 1).float()                    # (B, E, 1)
        ei = obs["edge_index"].reshape(-1, E, 2).long()                    # (B, E, 2)
        ef = dreamer_lite.symlog(obs["edge_feat"].reshape(-1, E, len(EDGE_FEATURES)).float())
        h = self.node_in(dreamer_lite.symlog(nf.reshape(-1, N, nf.shape[-1]).float())) * m  # (B, N, U)
        U = h.shape[-1]
        src, dst = ei[..., :1].expand(-1, -1, U), ei[..., 1:].expand(-1, -1, U)  # (B, E, U)
        for msg, upd in zip(self.msg, self.upd):
            e = msg(torch.cat([h.gather(1, src), h.gather(1, dst), ef], -1)) * em  # (B, E, U)
            agg = torch.zeros_like(h).scatter_add(1, dst, e)                       # (B, N, U)
            h = (h + upd(torch.cat([h, agg], -1))) * m
        mean = h.sum(1) / m.sum(1).clamp(min=1.0)                                  # (B, U)
        mx = h.masked_fill(m == 0, -1e4).max(1).values                             # (B, U)
        return self.out(torch.cat([mean, mx], -1)).reshape(*lead, self.embed_dim)


class GraphHeads(nn.Module):
    """Decoder of the high-level world model: L_graph of Eq. 3 and the action-space proposer (3.1.2).

    L_graph: squared error of the graph metrics (GRAPH_METRICS, see graph_metrics) predicted from
    the feature (paper: "we design several metrics to describe the graph and reconstruct these").
    Proposer: from the feature, M candidate attribute vectors (symlog space) and validity logits,
    so that imagination has candidates; trained on the generated ones (paper silent on its loss:
    masked squared error on attributes + validity cross-entropy, added to L_pred)."""

    def __init__(self, feat_dim, M, units=64, layers=2):
        super().__init__()
        self.M = M
        self.metrics = dreamer_lite.mlp(feat_dim, len(GRAPH_METRICS), units, layers)
        self.proposer = dreamer_lite.mlp(feat_dim, M * (A_DIM + 1), units, layers)

    def propose(self, feat):
        """(..., F) -> (attrs (..., M, 15) in symlog space, validity logits (..., M))."""
        out = self.proposer(feat).reshape(*feat.shape[:-1], self.M, A_DIM + 1)
        return out[..., :A_DIM], out[..., A_DIM]

    def loss(self, feat, obs):
        """(B, T, F) features, obs with metrics (B, T, 14), attrs (B, T, M, 15), valid (B, T, M)
        -> (B, T) L_graph + L_prop. The two parts of the last call stay in self.parts."""
        l_graph = ((self.metrics(feat) - obs["metrics"]) ** 2).sum(-1)
        attrs, vlogit = self.propose(feat)
        valid = obs["valid"].float()
        err = ((attrs - dreamer_lite.symlog(obs["attrs"])) ** 2).sum(-1)      # (B, T, M)
        l_attr = (err * valid).sum(-1) / valid.sum(-1).clamp(min=1)
        l_valid = F.binary_cross_entropy_with_logits(vlogit, valid, reduction="none").sum(-1)
        self.parts = {"graph": l_graph.mean().item(), "prop": (l_attr + l_valid).mean().item()}
        return l_graph + l_attr + l_valid


class SlotActor(nn.Module):
    """High-level actor π(slot | s_t, candidates): scores each candidate's attributes against the
    latent feature, logit_i = <f(feat), g(symlog(attrs_i))> (two small MLPs, a dot product: cheap
    for M candidates), and takes a masked softmax over the valid slots (3.1.2: "the nominated nodes
    and their geometrical attributes serve as the action space"), with unimix among the valid
    slots (DreamerV3's 1%)."""

    def __init__(self, feat_dim, units=32, unimix=0.01):
        super().__init__()
        self.f = dreamer_lite.mlp(feat_dim, units, units, 1)
        self.g = dreamer_lite.mlp(A_DIM, units, units, 1)
        self.unimix = unimix

    def probs(self, feat, attrs, valid, symlog_attrs=False):
        """feat (..., F), attrs (..., M, 15) (raw, or symlog if symlog_attrs), valid (..., M) bool
        -> (..., M) probabilities, exactly 0 on invalid slots."""
        a = attrs if symlog_attrs else dreamer_lite.symlog(attrs)
        logits = (self.g(a) @ self.f(feat).unsqueeze(-1))[..., 0]                  # (..., M)
        logits = logits.masked_fill(~valid, -torch.inf)
        n = valid.sum(-1, keepdim=True).clamp(min=1)
        p = (1 - self.unimix) * logits.softmax(-1) + self.unimix * valid.float() / n
        return torch.where(valid, p, torch.zeros_like(p))

    def logp_entropy(self, feat, attrs, valid, slot, symlog_attrs=False):
        """(..., F), (..., M, 15), (..., M), slot (...) long -> (log π(slot), H[π]), each (...)."""
        p = self.probs(feat, attrs, valid, symlog_attrs)
        logp = torch.log(p.clamp(min=1e-12))
        return logp.gather(-1, slot.unsqueeze(-1))[..., 0], -(p * logp).sum(-1)


class HighLevel(nn.Module):
    """The learned high level: world model (GraphEncoder -> RSSM -> GraphHeads, reward, continue;
    dreamer_lite.WorldModel gives Eq. 2-5), SlotActor, Critic and its slow copy, ReturnNorm."""

    def __init__(self, cfg, M):
        super().__init__()
        enc = GraphEncoder(cfg.gnn_units, GNN_ROUNDS, cfg.embed)
        rssm = dreamer_lite.RSSM(enc.embed_dim, A_DIM, cfg.deter, cfg.groups, cfg.classes, cfg.units)
        heads = GraphHeads(rssm.feat_dim, M, cfg.units, LAYERS)
        self.wm = dreamer_lite.WorldModel(enc, heads, rssm, cfg.units, LAYERS)
        self.actor = SlotActor(rssm.feat_dim, cfg.gnn_units)
        self.critic = dreamer_lite.Critic(rssm.feat_dim, cfg.units, LAYERS)
        self.slow_critic = dreamer_lite.Critic(rssm.feat_dim, cfg.units, LAYERS).requires_grad_(False)
        self.slow_critic.load_state_dict(self.critic.state_dict())
        self.retnorm = dreamer_lite.ReturnNorm()


def sample_slot(p, greedy=False):
    """(N, M) probabilities -> (N,) long slots (torch's generator, so seeded runs repeat)."""
    return p.argmax(-1) if greedy else torch.multinomial(p, 1)[:, 0]


class LearnedChooser:
    """High-level policy at acting time: posterior step of the RSSM on G^t, then a slot ~ π.
    hl: HighLevel; greedy: take the most probable slot instead of sampling."""

    def __init__(self, hl, greedy=False):
        self.hl, self.greedy = hl, greedy

    def reset(self):
        self.state = self.hl.wm.rssm.initial(1)
        self.prev = torch.zeros(1, A_DIM)  # a_{t-1}: symlog attrs of the last chosen candidate
        self.first = torch.ones(1)

    def choose(self, macros, valid, graph, metrics):
        x = {k: torch.as_tensor(v)[None] for k, v in graph_obs(graph, macros, valid, metrics).items()}
        wm = self.hl.wm
        with torch.no_grad():
            self.state = wm.rssm.obs_step(self.state, self.prev, wm.encoder(x), self.first)
            p = self.hl.actor.probs(wm.rssm.feat(self.state), x["attrs"], x["valid"])  # (1, M)
        slot = int(sample_slot(p, self.greedy)[0])
        self.prev, self.first = dreamer_lite.symlog(x["attrs"][:, slot]), torch.zeros(1)
        return slot


# -- its update: world model (Eq. 2-5), then actor-critic in imagination ----------------------------
def hl_row(x, prev_action, reward, is_first, is_terminal):
    """One replay row (dreamer_lite.Replay layout, one env): obs_t, a_{t-1}, r_t (the env reward
    summed over macro t-1), is_first, is_terminal. Stored compactly (float16 / int16)."""
    small = {"node_feat": np.float16, "edge_feat": np.float16, "attrs": np.float16, "edge_index": np.int16}
    row = {f"obs/{k}": np.asarray(v, small.get(k))[None] for k, v in x.items()}
    row.update(action=np.asarray(prev_action, np.float32)[None], reward=np.float32([reward]),
               is_first=np.float32([is_first]), is_terminal=np.float32([is_terminal]))
    return row


def hl_action(attrs):
    """A high-level action as the RSSM reads it: the chosen candidate's attributes (15,), symlog."""
    return dreamer_lite.symlog(torch.as_tensor(attrs)).numpy()


class HighLevelSteps:
    """The high-level replay (dreamer_lite.Replay, one env) and the step being recorded. add(x_t)
    stores x_t with a_{t-1} = prev (set it to a_t after the choice) and r_t = reward (the env reward
    summed over macro t-1, added to by the loop); new_episode() starts with a_0 = 0, is_first."""

    def __init__(self, capacity, rng):
        self.replay = dreamer_lite.Replay(capacity, 1, rng)
        self.new_episode()

    def new_episode(self):
        self.prev, self.reward, self.first = np.zeros(A_DIM, np.float32), 0.0, True

    def add(self, x, terminal=False):
        self.replay.add(hl_row(x, self.prev, self.reward, self.first, terminal))
        self.reward, self.first = 0.0, False


def to_batch(rows):
    """Replay sample {name: (B, T, ...)} -> tensors as WorldModel.loss reads them."""
    obs = {}
    for k, v in rows.items():
        if k.startswith("obs/"):
            t = torch.as_tensor(v)
            obs[k[4:]] = t.long() if k == "obs/edge_index" else t if t.dtype == torch.bool else t.float()
    out = {k: torch.as_tensor(v).float() for k, v in rows.items() if not k.startswith("obs/")}
    return {"obs": obs, **out}


def make_optimisers(hl, cfg):
    return {"wm": torch.optim.Adam(hl.wm.parameters(), WM_LR, eps=1e-8),
            "actor": torch.optim.Adam(hl.actor.parameters(), cfg.ac_lr, eps=1e-5),
            "critic": torch.optim.Adam(hl.critic.parameters(), cfg.ac_lr, eps=1e-5)}


def _step(opt, loss, params, clip):
    if not torch.isfinite(loss):
        raise FloatingPointError(f"loss is {loss.item()}")
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(params, clip)
    opt.step()


class ImaginedSlots:
    """The high-level policy in imagination: at each imagined state the proposer's candidates (3.1.2
    in imagination), a slot ~ π among them, and the slot's attributes as the action; the picks are
    kept for the actor loss. __call__: feat (N, F) -> attrs of the chosen slots (N, 15)."""

    def __init__(self, hl):
        self.hl, self.picks = hl, []

    def __call__(self, feat):
        attrs, vlogit = self.hl.wm.decoder.propose(feat)                      # (N, M, 15), (N, M)
        valid = (vlogit > 0) | (vlogit == vlogit.max(-1, keepdim=True).values)  # at least one slot
        slot = sample_slot(self.hl.actor.probs(feat, attrs, valid, symlog_attrs=True))
        self.picks.append((attrs, valid, slot))
        return attrs[torch.arange(len(slot)), slot]


def update(hl, opts, batch, cfg):
    """One world-model step on Eq. 2 (L_pred = L_graph + L_prop + L_rew + L_con, Eq. 3; L_dyn, L_rep
    with free bits, Eq. 4-5; betas 1, 0.5, 0.1 as DreamerV3), then one actor and critic step on
    imagined macro-action sequences from every posterior state. -> {name: float}."""
    loss, stats, states = hl.wm.loss(batch, FREE_NATS, BETAS)  # Eq. 2
    _step(opts["wm"], loss, hl.wm.parameters(), 1000.0)
    stats.update(hl.wm.decoder.parts)
    keep = torch.randperm(cfg.batch_size * cfg.seq_len)[:cfg.imag_starts]  # paper silent: a subset of starts
    start = {k: v.reshape(-1, v.shape[-1])[keep] for k, v in states.items()}  # (N, ...)
    start_cont = 1.0 - batch["is_terminal"].reshape(-1)[keep]  # (N,) c_0: a terminal start weighs 0
    policy = ImaginedSlots(hl)
    feat, _, reward, cont = hl.wm.imagine(start, policy, cfg.horizon)  # (H + 1, N, F), (H, N) x 2
    attrs, valid, slot = (torch.stack(v) for v in zip(*policy.picks))  # (H, N, M, 15), (H, N, M), (H, N)
    logp, ent = hl.actor.logp_entropy(feat[:-1], attrs, valid, slot, symlog_attrs=True)  # (H, N)
    a_loss, c_loss, ac = dreamer_lite.actor_critic_losses(feat, logp, ent, reward, cont, hl.critic,
                                                          hl.slow_critic, hl.retnorm, GAMMA, LAMBDA,
                                                          cfg.entropy, start_cont=start_cont)
    _step(opts["actor"], a_loss, hl.actor.parameters(), 100.0)
    _step(opts["critic"], c_loss, hl.critic.parameters(), 100.0)
    dreamer_lite.ema_update(hl.slow_critic, hl.critic, 0.02)
    return {k: float(v) for k, v in {**stats, **ac}.items()}


# == low-level behaviour model (Section 3.2) ===================================================
# Interface of a low level (3.2: "any of the existing policy models", plug-and-play):
#   reset()                      new episode
#   act(obs, macro) -> (a, done) obs: the env observation (dense, primitive level); macro: Macro.
#                                Returns a primitive action a (int) to take now, or done=True (then a
#                                is None) when the macro has ended: arrived, dug through, blocked,
#                                unsafe or out of step budget; self.outcome names why.
#   observe(obs, r, term, trunc) optional: the env's answer to the last action, called by the
#                                training loop (LearnedLowLevel learns from it).
# LearnedLowLevel is the paper's kind (4.1: a DreamerV3); PathExecutor after it is ours.

# -- learned low level (3.2; 4.1: "we also adopt DreamerV3 as our low-level behavior model") -----------
# 3.2: "neither the observation space nor the action space of the low-level behavior model is influenced by
# the high-level world model". Ours departs: it sees VoxelMine's dense observation plus MACRO_ENC, without which
# "execute this macro" cannot be learned (and, with --ll-view ego, its cube turned into its own frame with the
# target cell marked). Each macro is one low-level episode for dreamer_lite
# (is_first at its start, the RSSM starts afresh): arrival is terminal, the step budget a truncation.
MACRO_ENC = ("is_frontier", "is_digband", "below", "level", "above", "forward", "right", "up", "budget_left")
LOW_LEVELS = ("scripted", "learned")
LL_VIEWS = ("world", "ego")  # the learned low level's block cube: as the env gives it, or ego_view's
TARGET_MARK = envs.NUM_BLOCK_IDS  # ego_view: the target cell's id + TARGET_MARK (ids 11..21: "target, stone", ...)


def macro_encoding(macro, position, facing, budget_left):
    """(9,) float32 (MACRO_ENC) of a Macro for an agent at world cell position (3,) facing 0..3:
    type one-hot (frontier, digband), dig band one-hot (below, level, above), the target's offset in
    the agent's frame in cells (forward along the facing, right = the turn_right side, up = +y) and
    the fraction of the macro's step budget left. dreamer_lite's encoder symlogs it."""
    dx, dy, dz = (int(t) - int(p) for t, p in zip(macro.target, position))
    (fx, fz), (rx, rz) = envs.FACING_DIRS[facing], envs.FACING_DIRS[(facing + 1) % 4]
    kind, band = np.eye(2)[macro.type - 1], np.eye(3)[macro.band]
    return np.concatenate([kind, band, [dx * fx + dz * fz, dx * rx + dz * rz, dy, budget_left]]).astype(np.float32)


def ego_view(voxels, position, facing, target):
    """The learned low level's cube with --ll-view ego (ours, not in the paper): voxels (n, n, n) [x, y, z] around
    the feet turned into the agent's frame -> (n, n, n) [right, up, forward] (the axes of macro_encoding), with
    the macro's target cell, where inside the cube, marked as its id + TARGET_MARK. "The target is the block in
    front of the head" is then one fixed input cell, whatever the facing."""
    n = voxels.shape[0]
    c = n // 2
    (fx, fz), (rx, rz) = envs.FACING_DIRS[facing], envs.FACING_DIRS[(facing + 1) % 4]
    r, f = np.meshgrid(np.arange(n) - c, np.arange(n) - c, indexing="ij")  # (n, n) right, forward offsets
    ego = voxels[c + r * rx + f * fx, :, c + r * rz + f * fz].transpose(0, 2, 1).copy()  # (right, up, forward)
    dx, dy, dz = (int(t) - int(p) for t, p in zip(target, position))
    cell = np.array((dx * rx + dz * rz, dy, dx * fx + dz * fz)) + c
    if ((cell >= 0) & (cell < n)).all():
        ego[tuple(cell)] += TARGET_MARK
    return ego


def macro_distance(macro, position):
    """Cells still to go: frontier, L1 from the feet to the target cell; digband, L1 from the nearer
    of feet and head to the target block, minus 1 (0: within a dig action's reach)."""
    t, p = np.asarray(macro.target), np.asarray(position)
    if macro.type == FRONTIER:
        return int(np.abs(t - p).sum())
    return int(max(min(np.abs(t - p).sum(), np.abs(t - p - (0, 1, 0)).sum()) - 1, 0))


def macro_reward(env_reward, d_prev, d_now, arrived, progress=Config.ll_progress, bonus=Config.ll_bonus,
                 cost=Config.ll_cost):
    """Reward of one low-level step (our design; the paper gives none): the env reward, plus
    `progress` per cell of distance gained (macro_distance; a difference of potentials, so walking
    back and forth earns nothing), `bonus` on arrival, minus `cost` per step."""
    return float(env_reward + progress * (d_prev - d_now) + bonus * arrived - cost)


def hindsight(batch, rng, frac, band_edges, progress=Config.ll_progress, bonus=Config.ll_bonus, cost=Config.ll_cost):
    """Hindsight relabelling of replayed low-level sequences (Andrychowicz et al. 2017; ours, --ll-relabel, not in
    the paper): every stored macro episode is also an example of reaching each cell it reached. For a `frac` of the
    sequences of `batch` (dreamer_lite replay rows {name: (B, T, ...)}), a row j is drawn, then a later row k of the
    same low-level episode; the cell the agent stood on at k becomes a frontier macro's target for the episode's
    rows i..k in the sequence (macro_encoding recomputed, its budget left kept), their reward macro_reward for it
    (the row i without a predecessor pays env reward - cost), row k arrives (terminal) and row k + 1 starts a new
    low-level episode (is_first) with its own labels. -> a relabelled copy of batch."""
    out = {k: v.copy() for k, v in batch.items()}
    pos, facing, first, macro = batch["obs/position"], batch["obs/facing"], batch["is_first"], batch["obs/macro"]
    B, T = first.shape
    for b in np.flatnonzero(rng.random(B) < frac):
        starts = np.flatnonzero(first[b])
        j = int(rng.integers(T - 1))
        i = int(starts[starts <= j].max()) if (starts <= j).any() else 0  # this episode's first row here
        e = int(starts[starts > j].min()) if (starts > j).any() else T  # the next episode's
        if e - j < 2:
            continue
        k = int(rng.integers(j + 1, e))  # the row whose cell becomes the target
        target = tuple(int(v) for v in pos[b, k])
        m = Macro(FRONTIER, target, int(band_of_dy(target[1] - int(pos[b, i][1]), band_edges)))
        d = [macro_distance(m, pos[b, t]) for t in range(i, k + 1)]
        for t in range(i, k + 1):
            out["obs/macro"][b, t] = macro_encoding(m, pos[b, t], int(facing[b, t]), float(macro[b, t, -1]))
            if t > i:
                out["reward"][b, t] = macro_reward(batch["env_reward"][b, t], d[t - i - 1], d[t - i], t == k,
                                                   progress, bonus, cost)
            elif not first[b, i]:
                out["reward"][b, t] = batch["env_reward"][b, t] - cost
        out["is_terminal"][b, i:k] = 0.0
        out["is_terminal"][b, k] = 1.0
        if k + 1 < e:  # the rest of the original episode starts afresh, as a row after a reset does
            out["is_first"][b, k + 1], out["reward"][b, k + 1], out["action"][b, k + 1] = 1.0, 0.0, 0.0
    return out


class LowLevelLearner:
    """The learned low level's model and data across episodes and checkpoints: a dreamer_lite.Agent
    (VoxelMine defaults, the flat baseline's size, as 4.1 keeps "the same model size") on the env's
    observation space plus "macro" (MACRO_ENC), its replay and its update schedule (train_ratio
    replayed steps per low-level step, dreamer_lite's VoxelMine default; uniform random actions for the
    first `prefill` steps); with cfg.ll_relabel, each replayed batch is relabelled in hindsight first."""

    def __init__(self, env_space, cfg, seed):
        self.relabel = (cfg.ll_relabel, GraphConfig.band_edges,
                        dict(progress=cfg.ll_progress, bonus=cfg.ll_bonus, cost=cfg.ll_cost))
        kv, _ = dreamer_lite.ENV_DEFAULTS["VoxelMine-v0"]
        self.dcfg = dreamer_lite.Config(**{**kv, "env": "VoxelMine-v0", "seed": seed, "prefill": cfg.ll_prefill})
        dreamer_lite.validate(self.dcfg)
        self.view, spaces = cfg.ll_view, dict(env_space.spaces)
        if self.view == "ego":  # the marked target ids 11..21 too
            spaces["voxels"] = gym.spaces.Box(0, 2 * envs.NUM_BLOCK_IDS - 1, spaces["voxels"].shape, np.uint8)
        self.space = gym.spaces.Dict({**spaces, "macro": gym.spaces.Box(
            -np.inf, np.inf, (len(MACRO_ENC),), np.float32)})
        self.agent = dreamer_lite.Agent(self.space, len(envs.VOXELMINE_ACTIONS), self.dcfg, torch.device("cpu"))
        self.agent.wm.decoder.scales["macro"] = cfg.ll_macro_scale  # the actor sees the macro only via the latent
        self.rng = np.random.default_rng((seed, 1))  # the replay's sampling
        self.replay = dreamer_lite.Replay(self.dcfg.replay_size, 1, self.rng)
        self.steps, self.updates, self.credit, self.losses = 0, 0, 0.0, []

    def act(self, state, row, learn):
        """Store the replay row (if learn), pick a_t (random while prefilling), and run the updates
        this step has earned. -> (state, action int)."""
        t = dreamer_lite.to_torch(row, self.space, self.agent.device)
        state, a = self.agent.act(state, t["obs"], t["action"], t["is_first"],
                                  random=learn and self.steps < self.dcfg.prefill)
        if learn:
            self.replay.add(row)
            self.steps += 1
            if self.steps >= self.dcfg.prefill:
                self.credit += self.dcfg.train_ratio / (self.dcfg.batch_size * self.dcfg.seq_len)
            while self.credit >= 1.0:
                batch = self.replay.sample(self.dcfg.batch_size, self.dcfg.seq_len)
                if self.relabel[0]:
                    batch = hindsight(batch, self.rng, self.relabel[0], self.relabel[1], **self.relabel[2])
                self.losses.append(self.agent.update(dreamer_lite.to_torch(batch, self.space, self.agent.device)))
                self.updates, self.credit = self.updates + 1, self.credit - 1.0
        return state, int(a[0].argmax())

    def state_dict(self):
        return {**{k: m.state_dict() for k, m in self.agent.modules().items()}, "replay": self.replay.state_dict(),
                "rng": self.rng.bit_generator.state, "counters": (self.steps, self.updates, self.credit)}

    def load_state_dict(self, s):
        for k, m in self.agent.modules().items():
            m.load_state_dict(s[k])
        self.replay.load_state_dict(s["replay"])
        self.rng.bit_generator.state = s["rng"]
        self.steps, self.updates, self.credit = s["counters"]


class LearnedLowLevel:
    """The paper's kind of low level (3.2, 4.1: a learned policy), acting with a LowLevelLearner.

    constructor: the caller's EmbodiedGraphConstructor (read for arrival: a digband is dug once its
    target block is known to be open); learner: LowLevelLearner; learn: store rows and train
    (False: evaluation). A macro ends on arrival (frontier: the feet on the target cell; digband: the
    target block dug), or when its `budget` steps are spent (outcome "budget", or "blocked" if it got no
    nearer, which makes the target taboo as a blocked PathExecutor macro does). observe() takes the
    env's reward and the episode end (training loop only)."""

    def __init__(self, constructor, learner, learn=True, budget=160, reward_kw=None, dig_work=Config.ll_dig_work):
        self.con, self.learner, self.learn, self.budget = constructor, learner, learn, budget
        self.reward_kw, self.dig_work = reward_kw or {}, dig_work
        self.reset()

    def reset(self):
        self.macro, self.outcome, self.env_reward = None, None, 0.0

    def _target_block(self):
        """The fused map's block id at the macro's target (UNKNOWN outside the ROI map)."""
        t = np.asarray(self.macro.target) - self.con.roi.origin
        if not ((t >= 0).all() and (t < self.con.cfg.S).all()):
            return envs.UNKNOWN
        return int(self.con.roi.grid[tuple(t)])

    def _arrived(self, obs):
        if self.macro.type == FRONTIER:
            return tuple(int(v) for v in obs["position"]) == self.macro.target
        b = self._target_block()
        return b != envs.UNKNOWN and not envs.IS_SOLID[b]

    def _to_go(self, obs):
        """What the progress reward pays for: macro_distance, plus (dig_work, a dig band) the consecutive dig
        actions the target block still needs (envs.HARDNESS less the hits so far), so each hit on the block it
        was sent to earns as a step toward it does, and hits elsewhere earn nothing (ours, --ll-dig-work)."""
        d = macro_distance(self.macro, obs["position"])
        if self.dig_work and self.macro.type == DIGBAND:
            d += max(int(envs.HARDNESS[self._target_block()]) - self.hits, 0)
        return d

    def _row(self, obs, first, terminal=False):
        """One dreamer_lite replay row for this step; its reward is macro_reward since the last row."""
        d, arrived = self._to_go(obs), (not first) and self._arrived(obs)
        r = 0.0 if first else macro_reward(self.env_reward, self.d, d, arrived, **self.reward_kw)
        env_reward, self.d, self.env_reward = self.env_reward, d, 0.0
        x = {k: np.asarray(v)[None] for k, v in obs.items()}
        if self.learner.view == "ego":
            x["voxels"] = ego_view(obs["voxels"], obs["position"], int(obs["facing"]), self.macro.target)[None]
        x["macro"] = macro_encoding(self.macro, obs["position"], int(obs["facing"]),
                                    1.0 - self.steps / self.budget)[None]
        row = dreamer_lite.make_row(x, np.array([self.prev]), np.array([r]), np.array([first]),
                                    np.array([terminal or arrived]), len(envs.VOXELMINE_ACTIONS))
        row["env_reward"] = np.array([env_reward], np.float32)  # what hindsight() recomputes rewards from
        return row, arrived

    def act(self, obs, macro):
        """(action, done) for this step of `macro` (the interface at the head of this part)."""
        if macro is not self.macro:  # a new macro: a new low-level episode
            self.macro, self.steps, self.prev, self.outcome, self.hits = macro, 0, 0, None, 0
            self.state = self.learner.agent.wm.rssm.initial(1)
            if self._arrived(obs):
                return self._end("arrived")
            row, _ = self._row(obs, first=True)
            self.d0 = self.d  # distance at the start (a budget end without progress reads as blocked)
        else:
            row, arrived = self._row(obs, first=False)
            if arrived or self.steps >= self.budget:
                if self.learn:  # the macro's last row: terminal on arrival, a truncation on budget
                    self.learner.replay.add(row)
                if arrived:
                    return self._end("arrived" if macro.type == FRONTIER else "dug")
                return self._end("budget" if self.d < self.d0 else "blocked")  # no ground gained: blocked
        self.state, self.prev = self.learner.act(self.state, row, self.learn)
        hit = envs.dig_cell(self.prev, obs["position"], int(obs["facing"])) == tuple(macro.target)
        self.steps, self.hits = self.steps + 1, self.hits + 1 if hit else 0  # the env's count resets likewise
        return self.prev, False

    def observe(self, obs, reward, terminated, truncated):
        """The env's answer to the last action. The episode's end closes the running macro's
        low-level episode (terminal if the agent died)."""
        self.env_reward += float(reward)
        if (terminated or truncated) and self.macro is not None:
            if self.learn:
                self.learner.replay.add(self._row(obs, first=False, terminal=terminated)[0])
            self._end("died" if terminated else "time")

    def _end(self, why):
        self.outcome, self.macro = why, None
        return None, True


# -- scripted low level (ours: the upper bound of a perfect low level, not in the paper) --------------
# A BFS walker and digger on the constructor's fused map, VoxelMine's actions; the default low level.
# move kinds of the walk graph (the same moves as Eq. 7 with step_moves): flat, step up, step down
MOVES = tuple((dx, dy, dz) for dy in (0, 1, -1) for dx, dz in H4)
# block offsets (from the feet cell) a dig action reaches: front feet/head, under the feet, above the head
DIG_REACH = tuple((dx, dy, dz) for dy in (0, 1) for dx, dz in H4) + ((0, -1, 0), (0, 2, 0))


def path_field(goal, walk, clear, start, max_iter=96):
    """Reverse BFS over walk moves: moves from every cell to the nearest goal cell, vectorised.

    goal, walk, clear (S, S, S) bool: goal cells, walkable cells (Eq. 6), walkable cells with head
    room for a step (air at y + 2); start (3,) ROI cell. A flat move needs walk at both ends, a step
    up clear at the lower start, a step down clear at the lower end (the moves of Eq. 7). Stops once
    start is reached (all cells nearer the goal are then final). Returns dist (S, S, S) float32,
    inf where not reached."""
    dist = np.full(goal.shape, np.inf, np.float32)
    wave = goal & walk
    seen = wave.copy()
    dist[wave] = 0
    for k in range(1, max_iter + 1):
        if not wave.any() or seen[tuple(start)]:
            break
        to_walk = np.zeros_like(wave)   # predecessors that must be walkable: flat or step down
        to_clear = np.zeros_like(wave)  # predecessors that must be clear: step up
        wave_c = wave & clear
        for dx, dz in H4:  # out[p] |= a[p + m]  <=>  shift by -m
            _or_shifted(to_walk, wave, (-dx, 0, -dz))
            _or_shifted(to_walk, wave_c, (-dx, 1, -dz))    # p -> p + (dx, -1, dz), a step down
            _or_shifted(to_clear, wave, (-dx, -1, -dz))   # p -> p + (dx, 1, dz), a step up
        wave = ((walk & to_walk) | (clear & to_clear)) & ~seen
        seen |= wave
        dist[wave] = k
    return dist


class PathExecutor:
    """Scripted low level (ours, not in the paper; the default): BFS path planning and digging on the
    fused map, the upper bound of a perfect low level for the 3.2 interface.

    constructor: the EmbodiedGraphConstructor the caller fuses every observation into (its ROI
    map is read here, before each act()). Frontier macro: walk the BFS-shortest path (path_field)
    to the target cell; done on arrival. Digband macro: walk to a cell next to the target block,
    dig it, then dig `dig_len` steps on in the band's direction: below -> staircase down (dig the
    floor, tunnel one forward), level -> 2-high tunnel, above -> climb (dig above the head, pillar
    up on a dirt/stone block from the inventory); done when dug through. Ore reflex (paper
    silent; the low level sees dense observations): a known iron/gold/diamond not yet in the
    inventory within `ore_reach` cells is dug out first (walking, else tunnelling to it), and then
    the macro ends (ore_reflex=False: off). Safety: never steps into known lava (walkable cells
    are air), never digs a block with known lava among its 6 neighbours, never digs the floor down
    to the known lava level (_floor_ok; lava_rule=False: off), and plugs or flees lava that starts
    flowing in (_escape). Every macro has a step budget; blocked / unsafe / budget end it early (the
    reason is kept in self.outcome). act() takes these steps in this order each call.
    """

    def __init__(self, constructor, dig_len=4, ore_reach=8, budget=160, ore_reflex=True, lava_rule=True):
        self.con, self.dig_len, self.ore_reach, self.budget = constructor, dig_len, ore_reach, budget
        # hand-written task knowledge, not the paper's: each can be switched off (--no-ore-reflex,
        # --no-lava-rule) to see what the high level does without it
        self.ore_reflex, self.lava_rule = bool(ore_reflex), bool(lava_rule)
        self.reset()

    def reset(self):
        self.macro, self.goal, self.field = None, None, None
        self.bad_ores = set()  # ore cells found unreachable or unsafe this episode
        self.seen, self.flee = {}, 0  # lava reflex: last step's blocks touching the agent, steps to flee
        self.outcome = None    # why the last macro ended: arrived, dug, blocked, unsafe, budget

    # -- map views (ROI frame; agent feet at (c, c, c) after fuse) ---------------------------------
    def _views(self, obs):
        con = self.con
        self.o = con.roi.origin                              # (3,) world cell of ROI (0, 0, 0)
        self.c = np.full(3, con.cfg.S // 2)
        self.grid, self.m, self.walk = con.roi.grid, con.masks, con.walk
        self.clear = self.walk & shift(self.m["air"], (0, -2, 0), False)
        self.lava = self.grid == envs.LAVA
        c, r = self.c[0], 8  # lava level: top of the known lava within 8 columns (ROI y; -1: none)
        ys = np.flatnonzero(self.lava[max(c - r, 0):c + r + 1, :, max(c - r, 0):c + r + 1].any((0, 2)))
        self.lava_top = int(ys.max()) if len(ys) else -1
        self.f = int(obs["facing"])
        self.inv = obs["inventory"]

    def _inside(self, roi):
        return bool((roi >= 0).all() and (roi < self.walk.shape[0]).all())

    def _at(self, a, roi):
        """a[roi] (a bool (S, S, S)) with cells beyond the ROI reading False."""
        return bool(a[tuple(roi)]) if self._inside(roi) else False

    def _diggable(self, roi):
        """Safe to dig: a diggable block without known lava among its 6 neighbours."""
        if not self._at(self.m["dig"], roi):
            return False
        return not any(self._at(self.lava, roi + np.array(d)) for d in
                       ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)))

    def _floor_ok(self):
        """The block under the feet may be dug: safe to dig (_diggable), and the agent, one cell
        lower then, stays above the known lava level (paper silent; the lava of risk Eq. 11 is a
        layer: digging down into it, blind, is how most deaths happened). Ore goals may go lower."""
        below = self.c + (0, -1, 0)
        return self._diggable(below) and (not self.lava_rule or self.goal.type == ORE
                                          or below[1] > self.lava_top)

    def _turn(self, fdir):
        return envs.A_RIGHT if (fdir - self.f) % 4 in (1, 2) else envs.A_LEFT

    # -- one macro ----------------------------------------------------------------------------------
    def _start(self, macro):
        self.macro, self.steps, self.phase, self.outcome = macro, 0, "walk", None
        self._set_goal(macro)

    def _set_goal(self, goal):
        """goal: Macro. Sets the goal cells of the walk (ROI frame) and drops the path field."""
        self.goal, self.field, self.stairs, self.pos_stair = goal, None, 0, None

    def _stand_mask(self):
        """(S, S, S) bool, current ROI frame: the cells to walk to. Frontier: the target cell;
        digband / ore: walkable cells from which a dig action reaches the target (DIG_REACH)."""
        t = np.asarray(self.goal.target) - self.o
        stand = np.zeros_like(self.walk)
        for d in ((0, 0, 0),) if self.goal.type == FRONTIER else DIG_REACH:
            s = t - np.array(d)
            if self._inside(s):
                stand[tuple(s)] = True
        return stand & self.walk

    def _next_move(self, field, field_o):
        """Primitive action of one move down the distance field (computed in the frame with origin
        field_o), turning first; None if the agent's cell has no finite distance or no move fits."""
        p = self.c
        q0 = p + self.o - field_o  # agent cell in the field's frame
        d = field[tuple(q0)] if self._inside(q0) else np.inf
        if not np.isfinite(d):
            return None
        for m in MOVES:
            q, dst = q0 + np.array(m), p + np.array(m)
            if not self._inside(q) or field[tuple(q)] != d - 1:
                continue
            ok = {0: self._at(self.walk, p) and self._at(self.walk, dst),
                  1: self._at(self.clear, p) and self._at(self.walk, dst),
                  -1: self._at(self.walk, p) and self._at(self.clear, dst)}[m[1]]
            if ok:
                fdir = envs.FACING_DIRS.index((m[0], m[2]))
                return envs.A_FORWARD if self.f == fdir else self._turn(fdir)
        return None

    def _walk_action(self):
        """Next primitive action on the BFS-shortest path to the stand cells, or None if none. The
        field is kept while it leads on; a stale one (map changed, agent slipped) is replanned once."""
        for _ in range(2):
            if self.field is None:
                self.field = path_field(self._stand_mask(), self.walk, self.clear, self.c)
                self.field_o = self.o
            a = self._next_move(self.field, self.field_o)
            if a is not None:
                return a
            self.field = None
        return None

    def _escape(self):
        """Lava reflex (paper silent): lava that appears in a cell touching the feet or head, where
        the map held air or a block a step before, is flowing in. Plug it if it is in front at feet
        level (envs.plug_lava, as ScriptedMiner), else walk for 4 steps towards the nearest cells at
        least 3 cells from known lava (a BFS on the fused map; ScriptedMiner tunnels the other way).
        Lava seen for the first time (was UNKNOWN) is a pool, not a flow. Returns the action, or None
        when not fleeing (or there is no way out)."""
        p = self.c
        near = [p + np.array(d) for d in ((1, 0, 0), (-1, 0, 0), (0, 0, 1), (0, 0, -1))]
        touch = [tuple(int(v) for v in q) for q in near + [n + (0, 1, 0) for n in near] + [p + (0, 2, 0)]]
        now = {tuple(int(v) for v in q + self.o): int(self.grid[q]) for q in touch}  # world cell -> id
        was_open = lambda w: self.seen.get(w, envs.LAVA) not in (envs.LAVA, envs.UNKNOWN)
        if any(b == envs.LAVA and was_open(w) for w, b in now.items()):
            self.flee = 4
        self.seen = now
        if self.flee <= 0:
            return None
        self.flee -= 1
        dx, dz = envs.FACING_DIRS[self.f]
        a = envs.plug_lava(self._at(self.lava, p + (dx, 0, dz)), self.inv)
        if a is not None:
            return a
        hot = self.lava
        for _ in range(3):
            hot = n6(hot)
        self.field = None  # the macro's path is replanned after the escape
        return self._next_move(path_field(self.walk & ~hot, self.walk, self.clear, p, 16), self.o)

    # -- primitive moves (each an action, or None when blocked or unsafe) ---------------------------
    def _dig_down(self):
        return envs.A_DIG_DOWN if self._floor_ok() else None

    def _climb(self):
        """One action up a vertical shaft (envs.climb_step): dig above the head, else pillar up."""
        above = self.c + (0, 2, 0)
        return envs.climb_step(self._at(self.m["solid"], above), self._diggable(above),
                               self.inv[0] + self.inv[1] > 0 and self._at(self.m["air"], above))

    def _tunnel_ahead(self, fwd, can_step):
        """One action of a 2-high tunnel into ROI cell fwd (envs.tunnel_step): dig head, feet, step."""
        head = fwd + (0, 1, 0)
        return envs.tunnel_step(self._at(self.m["solid"], head), self._diggable(head),
                                self._at(self.m["solid"], fwd), self._diggable(fwd), can_step)

    def _dig_at(self, roi):
        """Primitive action that digs ROI cell roi from the agent's cell, turning first."""
        d = roi - self.c
        if d[0] == 0 and d[2] == 0:
            if d[1] == -1:
                return self._dig_down()
            return envs.A_DIG_UP if d[1] == 2 else None
        fdir = envs.FACING_DIRS.index((int(d[0]), int(d[2])))
        if self.f != fdir:
            return self._turn(fdir)
        return envs.A_DIG_F if d[1] == 0 else envs.A_DIG_FH

    def _tunnel_toward(self, t):
        """One action of a direct tunnel to ROI cell t (like envs.ScriptedMiner's approach):
        along the longer horizontal axis first (2-high), then down (dig the floor) or up (climb)."""
        d = t - self.c
        if d[0] == 0 and d[2] == 0:
            return self._dig_down() if d[1] < 0 else self._climb()
        step = (int(np.sign(d[0])), 0) if abs(d[0]) >= abs(d[2]) else (0, int(np.sign(d[2])))
        fdir = envs.FACING_DIRS.index(step)
        if self.f != fdir:
            return self._turn(fdir)
        fwd = self.c + np.array((step[0], 0, step[1]))
        return self._tunnel_ahead(fwd, self._at(self.walk, fwd))

    def _stair_action(self):
        """One action of the staircase in the goal band's direction (facing direction), or None
        when blocked. A stair step ends with a forward move (a rise when climbing); self.stairs
        counts them."""
        if self.goal.band == 0 and not self.lowered:  # staircase down: dig the floor first
            return self._dig_down()
        if self.goal.band == 2:  # climb: clear above the head, pillar up (a vertical shaft)
            return self._climb()
        dx, dz = envs.FACING_DIRS[self.f]
        fwd = self.c + np.array((dx, 0, dz))
        return self._tunnel_ahead(fwd, self._at(self.walk, fwd) and not self._at(self.lava, fwd + (0, -1, 0)))

    # -- one step of a macro: budget, lava escape, ore reflex, then walk or dig -------------------------
    def act(self, obs, macro):
        """(action, done) for this step of `macro` (see the interface above)."""
        self._views(obs)
        if macro is not self.macro:
            self._start(macro)
        self.steps += 1
        if self.steps > self.budget:
            return self._end("budget")
        a = self._escape()  # lava flowing in: plug it or flee
        if a is not None:
            return a, False
        self._ore_reflex()  # a known wanted ore nearby becomes the goal
        t = np.asarray(self.goal.target) - self.o  # the goal's ROI cell
        if self.goal.type == FRONTIER:
            return self._walk_to(t)
        return self._dig_block(t, np.asarray(obs["position"], np.int64))

    def _ore_reflex(self):
        """Hand-written, not the paper's (--no-ore-reflex: off): dig out a known wanted ore first."""
        if self.ore_reflex and self.goal.type != ORE:
            ore = self._visible_ore()
            if ore is not None:
                self._set_goal(Macro(ORE, ore, 1))
                self.phase = "walk"

    def _walk_to(self, t):
        """Frontier macro: one move down the BFS path to ROI cell t; done on arrival."""
        if (t == self.c).all():
            return self._end("arrived")
        a = self._walk_action()
        return (a, False) if a is not None else self._end("blocked")

    def _dig_block(self, t, pos):
        """Digband / ore macro: get next to the target block t (walk; tunnel to an ore), dig it, then
        (digband) dig on in its band's direction. pos (3,) world feet cell."""
        solid, rel = self._at(self.m["solid"], t), tuple(int(v) for v in t - self.c)
        if not solid:  # the block is open: gone before we came (walk phase), or dug by us
            return self._end("dug") if self.phase == "walk" else self._dig_on(pos)
        if not self._diggable(t):
            return self._fail("unsafe")
        if rel not in DIG_REACH:  # get next to the block
            a = self._walk_action()
            if a is None and self.goal.type == ORE:  # no walk there: tunnel to it
                a = self._tunnel_toward(t)
            return (a, False) if a is not None else self._fail("blocked")
        if self.phase == "walk":
            self.phase = "dig"
            self._new_stair(pos)  # digging a floor target counts as the first stair step's drop
        a = self._dig_at(t)
        return (a, False) if a is not None else self._fail("unsafe")

    def _dig_on(self, pos):
        """After the target block: dig_len stair steps on in the band's direction (an ore: done)."""
        if self.goal.type == ORE or self.stairs >= self.dig_len:
            return self._end("dug")
        if self.pos_stair is None:
            self._new_stair(pos)
        self.lowered |= pos[1] < self.y0  # did the last action move us down / up?
        self.raised |= pos[1] > self.y0
        if (pos[[0, 2]] != self.pos_stair[[0, 2]]).any() or self.raised:  # one stair step done
            self.stairs += 1
            self._new_stair(pos)
            if self.stairs >= self.dig_len:
                return self._end("dug")
        a = self._stair_action()
        return (a, False) if a is not None else self._end("blocked")

    def _new_stair(self, pos):
        self.pos_stair, self.y0, self.lowered, self.raised = pos.copy(), int(pos[1]), False, False

    def _end(self, why):
        self.outcome, self.macro, self.pos_stair = why, None, None
        return None, True

    def _fail(self, why):
        """End the macro as blocked / unsafe; an ore goal that failed is not retried."""
        if self.goal.type == ORE:
            self.bad_ores.add(self.goal.target)
        return self._end(why)

    def _visible_ore(self):
        """World cell of the nearest known wanted ore within ore_reach, or None."""
        r, c = self.ore_reach, self.c[0]
        win = self.grid[c - r:c + r + 1, c - r:c + r + 1, c - r:c + r + 1]
        for ore, slot in ((envs.DIAMOND, 4), (envs.GOLD, 3), (envs.IRON, 2)):  # id, inventory slot
            if self.inv[slot] > 0:
                continue
            cells = np.argwhere(win == ore) - r  # (k, 3) offsets from the agent
            if len(cells):
                for off in cells[np.argsort(np.abs(cells).sum(1), kind="stable")]:
                    w = tuple(int(v) for v in off + self.c + self.o)
                    if w not in self.bad_ores:
                        return w
        return None


# == the RWM agent (Sections 3.1-3.2) ===========================================================
# -- high-level choosers without a model (ablations of the learned high level, 3.1.2 action space) --
class UniformChooser:
    """Uniform choice among the valid candidate slots (ablation: no high-level model)."""

    def __init__(self, seed=0):
        self.seed, self.k = seed, 0  # episode count: episode k draws from rng (seed, k)

    def reset(self):
        self.rng = np.random.default_rng((self.seed, self.k))
        self.k += 1

    def choose(self, macros, valid, graph, metrics):
        """valid (M,) bool (macros.valid minus the agent's taboo targets) -> slot index."""
        return int(self.rng.choice(np.flatnonzero(valid)))


class GreedyChooser:
    """The valid slot of highest availability s_n (Eq. 11)."""

    def reset(self):
        pass

    def choose(self, macros, valid, graph, metrics):
        return int(np.argmax(np.where(valid, macros.score, -np.inf)))


class RWMAgent:
    """Hierarchical RWM agent with envs.evaluate's policy protocol (reset(env, obs), act(obs)).

    Every step: fuse the observation (3.1.1). When the current macro-action has ended: build G^t,
    generate the candidates (3.1.2), let the chooser pick a slot (a high-level step), and hand the
    macro to the low level (3.2), which returns primitive actions until it reports done. Targets of
    macros that ended without one primitive action or blocked are taboo for the rest of the episode
    (paper silent; without it a greedy chooser re-picks a dead candidate forever).
    chooser: object with reset() and choose(macros, valid, graph, metrics) -> slot.
    low_level: None (PathExecutor on this agent's constructor) or a factory constructor -> low level.
    """

    def __init__(self, chooser, cfg=GraphConfig(), low_level=None, seed=0):
        self.cfg, self.chooser = cfg, chooser
        self.con = EmbodiedGraphConstructor(cfg, envs.SEMANTIC, hazard_ids=(envs.LAVA,))
        self.low = (low_level or PathExecutor)(self.con)
        self.seed, self.episode = seed, 0
        self.stats = collections.Counter()  # macro outcomes, fallbacks, choices (type x band), lifetime

    def reset(self, env, obs):
        self.con.reset()
        self.low.reset()
        self.chooser.reset()
        self.H = env.size[1] if env is not None else 32
        self.rng = np.random.default_rng((self.seed, self.episode))
        self.episode += 1
        self.macro, self.macro_steps, self.taboo = None, 0, set()

    def high_level_obs(self, obs):
        """G^t, its candidates (3.1.2), the valid mask (minus taboo) and the graph metrics of the
        map fused so far; obs gives depth and health."""
        graph = self.con.graph()
        macros = generate_macro_actions(graph, self.cfg)
        valid = macros.valid & np.array([tuple(t) not in self.taboo for t in macros.target])
        metrics = graph_metrics(graph, macros, int(self.con.hazard.sum()), int(self.con.reachable.sum()),
                                float(obs["position"][1]) / self.H, float(obs["health"][0]) / 10.0)
        return graph, macros, valid, metrics

    def act(self, obs):
        """The primitive action for obs (envs.evaluate's protocol), high-level steps taken inside."""
        for _ in self.steps(obs):
            pass
        return self.action

    def steps(self, obs):
        """One env step as a generator: fuse obs (3.1.1); whenever no macro-action runs, take a
        high-level step (G^t -> candidates -> slot) and yield its record {graph, macros, valid, slot,
        metrics}, so that a training loop stores and learns from it before the low level acts on the
        macro. The primitive action to take is left in self.action."""
        self.con.fuse(obs["voxels"], obs["position"])  # 3.1.1 history fusion, every step
        for _ in range(4):  # a macro may end at once; then choose again (a few times at most)
            if self.macro is None:
                rec = self._choose(obs)
                if rec is None:
                    break
                yield rec
                self.macro, self.macro_steps = macro_of(rec["macros"], rec["slot"]), 0
                self.d_start = macro_distance(self.macro, obs["position"])
            a, done = self.low.act(obs, self.macro)
            if not done:
                self.macro_steps += 1
                self.stats[f"{self._kind()}_action_{envs.VOXELMINE_ACTIONS[int(a)]}"] += 1
                self.action = int(a)
                return
            self._end_macro(obs)
        self.stats["fallback"] += 1  # no usable candidate: one random move/turn/dig, then try again
        self.action = int(self.rng.choice([envs.A_FORWARD, envs.A_LEFT, envs.A_RIGHT, envs.A_DIG_F,
                                           envs.A_DIG_FH, envs.A_UP]))

    def _choose(self, obs):
        """High-level step: G^t -> candidates -> slot. Returns its record, or None if no candidate."""
        graph, macros, valid, metrics = self.high_level_obs(obs)
        if not valid.any():
            return None
        slot = self.chooser.choose(macros, valid, graph, metrics)
        self.stats[f"chose_{('frontier', 'digband')[macros.type[slot] - 1]}_{BANDS[macros.band[slot]]}"] += 1
        return {"graph": graph, "macros": macros, "valid": valid, "slot": slot, "metrics": metrics}

    def _kind(self):
        return ("frontier", "digband")[self.macro.type - 1]

    def _end_macro(self, obs):
        """Count how the macro ended (per type: count, completed, steps, cells gained); make its
        target taboo if it ended at once or blocked."""
        outcome, kind = getattr(self.low, "outcome", "done"), self._kind()
        self.stats[outcome] += 1
        self.stats[f"{kind}_macros"] += 1
        self.stats[f"{kind}_completed"] += outcome in ("arrived", "dug")
        self.stats[f"{kind}_steps"] += self.macro_steps
        self.stats[f"{kind}_gained"] += self.d_start - macro_distance(self.macro, obs["position"])
        if self.macro_steps == 0 or outcome in ("blocked", "unsafe"):
            self.taboo.add(self.macro.target)
        self.macro = None

    def observe(self, obs, reward, terminated, truncated):
        """The env's answer to the last action (training loop only), for a low level that learns
        from it (one with an observe method, e.g. LearnedLowLevel)."""
        if hasattr(self.low, "observe"):
            self.low.observe(obs, reward, terminated, truncated)


CHOOSERS = ("uniform", "greedy", "learned")


def low_level(cfg, learner=None, learn=False):
    """Factory constructor -> low level for RWMAgent: the PathExecutor with cfg's rule switches, or
    (cfg.low_level learned) a LearnedLowLevel acting with `learner` (a LowLevelLearner)."""
    if cfg.low_level == "learned":
        kw = {"progress": cfg.ll_progress, "bonus": cfg.ll_bonus, "cost": cfg.ll_cost}
        return functools.partial(LearnedLowLevel, learner=learner, learn=learn, budget=cfg.macro_budget,
                                 reward_kw=kw, dig_work=cfg.ll_dig_work)
    return functools.partial(PathExecutor, ore_reflex=cfg.ore_reflex, lava_rule=cfg.lava_rule,
                             budget=cfg.macro_budget)


def make_chooser(name, hl, seed):
    """The high level named in CHOOSERS; learned acts with the HighLevel hl."""
    return {"uniform": lambda: UniformChooser(seed), "greedy": GreedyChooser,
            "learned": lambda: LearnedChooser(hl)}[name]()


# == training (the high level: Eq. 2-5 and actor-critic; a learned low level online) ===============
METRIC_FIELDS = ("episode", "env_step", "hl_step", "updates", "return", "length", "died", "materials",
                 "success", "wm", "graph", "prop", "rew", "con", "dyn", "rep", "actor", "critic", "entropy",
                 "ret", "macros", "completed", "ll_updates", "ll_wm", "ll_actor", "ll_ret", "sps", "wall")
# macros / completed: macro-actions that ended in the episode / that arrived or dug; ll_: the learned low level
TIMING_FIELDS = ("sps", "wall")  # the only columns that differ between two runs of one seed


def world_size(cfg):
    """VoxelMine's (W, H, D) for cfg.world_width."""
    return (cfg.world_width, 32, cfg.world_width)


def validate(cfg):
    """Clear errors for impossible configs before any work."""
    for what, value, allowed in (("task", cfg.task, envs.VOXELMINE_TASKS), ("chooser", cfg.chooser, CHOOSERS),
                                 ("low level", cfg.low_level, LOW_LEVELS),
                                 ("frontier rule", cfg.frontier, FRONTIERS), ("low-level view", cfg.ll_view, LL_VIEWS)):
        if value not in allowed:
            raise ValueError(f"unknown {what} {value!r}; allowed: {', '.join(allowed)}")
    envs.check_eval_worlds(cfg.eval_seed, "eval_seed")
    if cfg.world_width < 16:
        raise ValueError(f"world_width must be >= 16 (VoxelMine's smallest world), got {cfg.world_width}")
    if cfg.steps < 0 or cfg.eval_episodes < 0 or cfg.fig_every < 0:
        raise ValueError("steps, eval_episodes and fig_every must be >= 0")
    if min(cfg.max_steps, cfg.batch_size, cfg.seq_len, cfg.horizon, cfg.ckpt_every, cfg.train_every,
           cfg.imag_starts, cfg.macro_budget) < 1:
        raise ValueError("max_steps, batch_size, seq_len, horizon, ckpt_every, train_every, imag_starts "
                         "and macro_budget must be >= 1")
    if cfg.ll_macro_scale < 0 or cfg.ll_prefill < dreamer_lite.Config.seq_len:
        raise ValueError(f"ll_macro_scale must be >= 0 and ll_prefill >= {dreamer_lite.Config.seq_len} (one "
                         f"dreamer_lite sequence), got {cfg.ll_macro_scale}, {cfg.ll_prefill}")
    if not 0.0 <= cfg.ll_relabel <= 1.0:
        raise ValueError(f"ll_relabel is a share of replayed sequences, in [0, 1]; got {cfg.ll_relabel}")
    if cfg.ll_relabel and cfg.ll_view == "ego":
        raise ValueError("--ll-relabel relabels the macro encoding only, not ego_view's marked target cell: "
                         "use it with --ll-view world")
    if cfg.prefill < cfg.seq_len or REPLAY_SIZE < cfg.prefill:
        raise ValueError(f"need seq_len <= prefill <= {REPLAY_SIZE} (the replay), got {cfg.seq_len}, "
                         f"{cfg.prefill}")


def train(cfg):
    """Act for cfg.steps env steps with the RWM agent (training the high level if learned), then
    evaluate. Writes config.json, metrics.csv (one row per episode), checkpoint.pt, graph figures
    and eval.json into the run folder; returns the summary dict."""
    validate(cfg)
    run = Run(cfg)
    hl, opts, hls, env, learner, n = run.hl, run.opts, run.hls, run.env, run.learner, run.n
    learn = cfg.chooser == "learned"
    chooser = make_chooser(cfg.chooser, hl, cfg.seed)
    chooser.k = n["episode"]  # uniform: episode k draws from (seed, k), also after a resume
    agent = RWMAgent(chooser, run.gcfg, low_level=low_level(cfg, learner, learn=True), seed=cfg.seed)
    bar = None if cfg.quiet else tqdm.tqdm(total=cfg.steps, initial=min(n["env_step"], cfg.steps),
                                           unit="step")
    t0 = time.time() - n["wall"]
    try:
        while n["env_step"] < cfg.steps:
            t_ep, s0, done0 = time.time(), n["env_step"], macro_counts(agent.stats)
            obs, _ = env.reset(seed=envs.train_world(cfg.seed, n["episode"]))  # never an eval world
            agent.episode = n["episode"]
            agent.reset(env.unwrapped, obs)
            hls.new_episode()
            ret, done, losses = 0.0, False, []
            while not done and n["env_step"] < cfg.steps:  # the budget is exact: it may cut the last episode
                for rec in agent.steps(obs):  # each macro-action chosen now is a high-level step t:
                    hls.add(graph_obs(rec["graph"], rec["macros"], rec["valid"], rec["metrics"]))  # x_t, a_{t-1}, r_t
                    hls.prev = hl_action(rec["macros"].attrs[rec["slot"]])                        # a_t
                    n["hl_step"] += 1
                    if learn and hls.replay.size >= cfg.prefill and n["hl_step"] % cfg.train_every == 0:
                        batch = to_batch(hls.replay.sample(cfg.batch_size, cfg.seq_len))
                        losses.append(update(hl, opts, batch, cfg))  # Eq. 2-5, then actor-critic in imagination
                        n["updates"] += 1
                    if cfg.fig_every and n["hl_step"] % cfg.fig_every == 0:
                        run.figure(agent.con, rec)
                obs, r, term, trunc, info = env.step(agent.action)  # the low level's primitive action
                agent.observe(obs, r, term, trunc)  # a learned low level stores and trains on it
                hls.reward += r  # r_{t+1} sums the env reward over the running macro
                ret, n["env_step"], done = ret + r, n["env_step"] + 1, term or trunc
                if bar is not None:
                    bar.update(1)
            if term:  # the terminal high-level step: the last macro's reward, c_t = 0
                agent.con.fuse(obs["voxels"], obs["position"])
                hls.add(graph_obs(*agent.high_level_obs(obs)), terminal=True)
            n["episode"] += 1
            n["wall"] = time.time() - t0
            row = run.log_episode(ret, info, losses, np.subtract(macro_counts(agent.stats), done0),
                                  (n["env_step"] - s0) / max(time.time() - t_ep, 1e-9))
            if bar is not None:
                bar.set_postfix(ep=n["episode"], ret=f"{ret:.0f}", wm=f"{row.get('wm', float('nan')):.2f}")
            if n["episode"] % cfg.ckpt_every == 0:
                run.checkpoint()
    except FloatingPointError as e:
        raise FloatingPointError(f"NaN/inf at env step {n['env_step']}, update {n['updates']}: {e}; "
                                 f"last good checkpoint kept at {run.ckpt}") from None
    finally:
        if bar is not None:
            bar.close()
        env.close()
    run.checkpoint()
    if cfg.gif:
        stitch_gif(run.dir)
    summary = {"run_dir": run.dir, **n}
    if cfg.eval_episodes:
        summary["eval"] = evaluate_run(cfg, hl, run.dir, n["env_step"], learner)
    return summary


class Run:
    """A training run's state and files: the high level (HighLevel, optimisers, HighLevelSteps), the
    env, a learned low level's LowLevelLearner (or None), the counters n, and the run folder with
    its config.json, metrics.csv, checkpoint.pt (resumed from with cfg.resume) and figures."""

    def __init__(self, cfg):
        self.cfg, low = cfg, "_learnedlow" if cfg.low_level == "learned" else ""
        self.dir = os.path.join(cfg.out, cfg.name or f"{cfg.task}_{cfg.chooser}{low}_s{cfg.seed}")
        self.ckpt, self.csv = os.path.join(self.dir, "checkpoint.pt"), os.path.join(self.dir, "metrics.csv")
        os.makedirs(self.dir, exist_ok=True)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.gcfg = GraphConfig(frontier=cfg.frontier)
        self.hl = HighLevel(cfg, 2 * self.gcfg.H_b * self.gcfg.K)
        self.opts = make_optimisers(self.hl, cfg)
        self.hls = HighLevelSteps(REPLAY_SIZE, self.rng)
        self.env = gym.make(envs.VOXELMINE_ID, task=cfg.task, max_steps=cfg.max_steps, size=world_size(cfg))
        self.learner = (LowLevelLearner(self.env.observation_space, cfg, cfg.seed)
                        if cfg.low_level == "learned" else None)
        self.n = {"episode": 0, "env_step": 0, "hl_step": 0, "updates": 0, "wall": 0.0}
        rows = self._resume() if cfg.resume else [list(METRIC_FIELDS)]
        with open(self.csv, "w", newline="") as f:
            csv.writer(f).writerows(rows)
        with open(os.path.join(self.dir, "config_resume.json" if cfg.resume else "config.json"), "w") as f:
            json.dump(dataclasses.asdict(cfg), f, indent=2)  # a resume keeps the first run's config.json

    def _resume(self):
        """Load checkpoint.pt; returns the metrics.csv rows up to its episode."""
        if not os.path.exists(self.ckpt):
            raise FileNotFoundError(f"--resume: no checkpoint at {self.ckpt}")
        ck = torch.load(self.ckpt, weights_only=False)
        self.hl.load_state_dict(ck["hl"])
        for k, o in self.opts.items():
            o.load_state_dict(ck["opt_" + k])
        self.hls.replay.load_state_dict(ck["replay"])
        self.rng.bit_generator.state, self.n = ck["np_rng"], ck["counters"]
        if self.learner is not None:
            self.learner.load_state_dict(ck["low"])
        torch.set_rng_state(ck["torch_rng"])
        with open(self.csv, newline="") as f:  # drop rows logged after the checkpoint
            rows = list(csv.reader(f))
        return rows[:1] + [r for r in rows[1:] if int(r[0]) <= self.n["episode"]]

    def checkpoint(self):
        opt_states = {"opt_" + k: o.state_dict() for k, o in self.opts.items()}
        low = {"low": self.learner.state_dict()} if self.learner is not None else {}
        dreamer_lite.save_checkpoint(self.ckpt, {
            "hl": self.hl.state_dict(), **opt_states, "replay": self.hls.replay.state_dict(),
            "np_rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
            "counters": dict(self.n), "config": dataclasses.asdict(self.cfg), **low})

    def log_episode(self, ret, info, losses, macros, sps):
        """Append one metrics.csv row: counters, the episode, mean losses of its updates (high level,
        and ll_* of a learned low level), macros (ended, completed) in it. Returns the row."""
        mean = {k: float(np.mean([l[k] for l in losses])) for k in losses[0]} if losses else {}
        if self.learner is not None:
            ll = self.learner.losses
            mean.update({f"ll_{k}": float(np.mean([l[k] for l in ll])) for k in ("wm", "actor", "ret")}
                        if ll else {}, ll_updates=self.learner.updates)
            ll.clear()
        row = {**self.n, **mean, "return": ret, "length": info["steps"], "died": int(info["died"]),
               "materials": len(info["collected_at"]), "success": int(info["success"]),
               "macros": macros[0], "completed": macros[1], "sps": sps}
        with open(self.csv, "a", newline="") as f:
            csv.writer(f).writerow([f"{row[k]:.6g}" if isinstance(row.get(k), float) else row.get(k, "")
                                    for k in METRIC_FIELDS])
        return row

    def figure(self, con, rec):
        """graph_XXXXX.png of this high-level step (plot_graph)."""
        n = self.n
        path = os.path.join(self.dir, f"graph_{n['hl_step']:05d}.png")
        plot_graph(con, rec["graph"], rec["macros"], rec["slot"], path,
                   f"episode {n['episode']}, high-level step {n['hl_step']}")


# == evaluation (Table 1: SR / SL / SVR) ========================================================
def evaluate_run(cfg, hl, run_dir, trained_steps, learner=None):
    """Table 1 of the paper: SR / SL / SVR for stone, iron, gold, diamond from one set of episodes
    (envs.evaluate_ladder's protocol: every episode played to the time budget; worlds eval_seed ..
    eval_seed + eval_episodes - 1, never training worlds; a learned low level acts without
    training). Per macro type: how many ended, the share completed (arrived / dug) and the mean env
    steps each took. Writes eval.json and a copy named after the training budget, eval_s<steps>.json,
    which `python rwm.py table` reads."""
    # the evaluation's own randomness (choosers, sampled actions) comes from the training seed and the
    # first world, so two seeds of an untrained chooser are two samples, not one evaluation twice
    seed = int(np.random.SeedSequence([cfg.seed, cfg.eval_seed]).generate_state(1)[0])
    torch.manual_seed(seed)
    agent = RWMAgent(make_chooser(cfg.chooser, hl, seed), GraphConfig(frontier=cfg.frontier),
                     low_level=low_level(cfg, learner, learn=False), seed=seed)
    t = time.time()
    ev = envs.evaluate(agent, "diamond", cfg.eval_episodes, cfg.eval_seed, cfg.max_steps,
                       end_on_success=False, size=world_size(cfg))
    out = {"agent": "rwm", "chooser": cfg.chooser, "seed": cfg.seed, "steps": cfg.steps,
           "trained_steps": trained_steps, "frontier": cfg.frontier, "ore_reflex": cfg.ore_reflex,
           "lava_rule": cfg.lava_rule, "low_level": cfg.low_level, "episodes": cfg.eval_episodes,
           "seeds": [cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes - 1], "max_steps": cfg.max_steps,
           **({"world_width": cfg.world_width} if cfg.world_width != 32 else {}),
           **({"ll": ll_settings(cfg)} if cfg.low_level == "learned" else {}),
           "wall_s": time.time() - t, "table1": envs.ladder_metrics(ev["per_episode"]),
           "death_causes": dict(collections.Counter(e["death_cause"] for e in ev["per_episode"]
                                                    if e["died"])),
           "macro_outcomes": dict(agent.stats), "macro_types": macro_type_stats(agent.stats)}
    for name in ("eval.json", f"eval_s{cfg.steps}.json"):
        with open(os.path.join(run_dir, name), "w") as f:
            json.dump(out, f, indent=1)
    return out


def ll_settings(cfg):
    """The learned low level's settings (the ll_* fields of Config) -> {field: value}: what its Table 1 row names
    where they differ from the defaults."""
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(Config) if f.name.startswith("ll_")}


# A learned-low-level evaluation without an "ll" record ran before the ll_* settings were recorded (2026-12-23),
# when the code had no dig work, the world-frame view and a step cost of 0.01: the settings it ran with, for
# its Table 1 label.
LL_BEFORE_RECORDS = {"ll_cost": 0.01, "ll_dig_work": False, "ll_view": "world"}


def ll_label(settings):
    """' (--ll-view ego, --no-ll-dig-work, ...)' for the ll_* settings that differ from Config's defaults
    ('' if none)."""
    def flag(k, v):
        name = k.replace("_", "-")
        return (f"--{name}" if v else f"--no-{name}") if isinstance(v, bool) else f"--{name} {v}"
    changed = [flag(k, v) for k, v in settings.items() if v != Config.__dataclass_fields__[k].default]
    return f" ({', '.join(changed)})" if changed else ""


def macro_counts(stats):
    """(macro-actions ended, of them completed) so far, from RWMAgent.stats."""
    return (sum(stats.get(f"{k}_macros", 0) for k in ("frontier", "digband")),
            sum(stats.get(f"{k}_completed", 0) for k in ("frontier", "digband")))


def macro_type_stats(stats):
    """RWMAgent.stats -> {frontier|digband: {macros, completion, mean_steps, mean_gained, actions}}
    (completion: share that arrived / dug; mean_steps: env steps per macro; mean_gained: cells of
    macro_distance gained per macro; actions: share of each primitive action over its steps)."""
    out = {}
    for kind in ("frontier", "digband"):
        m = stats.get(f"{kind}_macros", 0)
        n = np.array([stats.get(f"{kind}_action_{a}", 0) for a in envs.VOXELMINE_ACTIONS], float)
        out[kind] = {"macros": m, "completion": stats.get(f"{kind}_completed", 0) / m if m else float("nan"),
                     "mean_steps": stats.get(f"{kind}_steps", 0) / m if m else float("nan"),
                     "mean_gained": stats.get(f"{kind}_gained", 0) / m if m else float("nan"),
                     "actions": {a: round(float(v), 4) for a, v in zip(envs.VOXELMINE_ACTIONS, n / max(n.sum(), 1))}}
    return out


# == reporting: Table 1 from the run folders, graph figures, the probes of the learned levels ========
def eval_key(e):
    """What an evaluation measured, without who ran it or how long it took: two evaluations with the
    same key are one measurement (a copied run folder, or runs that differ only in a setting their
    evaluation never reads), counted once by table_rows."""
    drop = {"seed", "wall_s", "name"}
    return json.dumps({k: v for k, v in e.items() if k not in drop}, sort_keys=True, default=str)


def pooled_sl(es, task):
    """SL pooled over every successful episode of the runs es (the mean of per-run SLs weighted by
    their successes); nan if no episode succeeded."""
    wins = np.array([round(e["table1"][task]["SR"] * e["episodes"]) for e in es], float)
    sl = np.array([e["table1"][task]["SL"] for e in es], float)
    return float((wins * np.nan_to_num(sl)).sum() / wins.sum()) if wins.sum() else float("nan")


def table_rows(evals):
    """Group Table 1 evaluations into rows and average over training seeds.

    evals: list of eval dicts (evaluate_run, dreamer_lite's eval.json, envs.py voxelmine's JSON), all
    on the same worlds; repeats of one measurement (eval_key) count once. A row is one agent x
    training budget x rule switches; per task it gets the mean over its runs of SR and SVR with the
    s.e. over runs (n >= 2) or, for a single run, the binomial s.e.; SL pooled over the successful
    episodes of all its runs. Returns a list of dicts: label, budget, n (runs), seeds, env_steps
    (the env steps each run trained), episodes (per run, the most), and per task {SR, SR_se, SL, SVR, SVR_se}."""
    groups = collections.defaultdict(dict)
    for e in evals:
        if e["agent"] == "rwm":
            learned_low = e.get("low_level", "scripted") == "learned"  # the rule switches are the executor's
            rules = "" if learned_low or (e["ore_reflex"] and e["lava_rule"]) else (
                " (no " + " / no ".join(r for r, on in (("ore reflex", e["ore_reflex"]),
                                                        ("lava rule", e["lava_rule"])) if not on) + ")")
            width = e.get("world_width", 32)
            low = ", learned low level" + ll_label(e.get("ll", LL_BEFORE_RECORDS)) if learned_low else ""
            label = (f"RWM {e['chooser']}{low}"
                     f"{'' if e['frontier'] == 'unknown' else ', Eq. 8 printed'}"
                     f"{'' if width == 32 else f', {width}-wide world'}{rules}")
            budget = e["steps"] if e["chooser"] == "learned" or learned_low else 0
        else:
            label, budget = e["agent"], e.get("steps", 0)
        groups[(label, budget)].setdefault(eval_key(e), e)
    rows = []
    for (label, budget), unique in groups.items():
        es = list(unique.values())
        row = {"label": label, "budget": budget, "n": len(es), "seeds": sorted(e.get("seed", 0) for e in es),
               "env_steps": sorted(e.get("trained_steps", e.get("steps", 0)) for e in es),
               "episodes": max(e["episodes"] for e in es)}
        for t in envs.VOXELMINE_TASKS:
            sr = np.array([e["table1"][t]["SR"] for e in es])
            svr = np.array([e["table1"][t]["SVR"] for e in es])
            if len(es) > 1:
                se = lambda a: float(a.std(ddof=1) / np.sqrt(len(a)))
            else:
                se = lambda a: float(np.sqrt(a[0] * (1 - a[0]) / es[0]["episodes"]))
            row[t] = {"SR": float(sr.mean()), "SR_se": se(sr), "SVR": float(svr.mean()), "SVR_se": se(svr),
                      "SL": pooled_sl(es, t)}
        rows.append(row)
    order = {"RWM learned": 0, "RWM uniform": 1, "RWM greedy": 2, "scripted": 3, "random": 4, "dreamer_lite": 5}
    return sorted(rows, key=lambda r: (order.get(r["label"].split(" (")[0].split(",")[0], 9), r["label"],
                                       r["budget"]))


def table_markdown(rows):
    """Table 1 as a markdown table: SR / SL per task and SVR, mean ± s.e. All tasks are scored on the
    same episodes played to the budget (envs.evaluate_ladder), so SVR (alive at the end) is one number
    per row; the paper's SVR differs per task because its episodes end on success."""
    out = ["| agent | training steps | env steps trained | seeds | stone | iron | gold | diamond | SVR |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cells = []
        for t in envs.VOXELMINE_TASKS:
            m = r[t]
            sl = "–" if m["SL"] != m["SL"] else f"{m['SL']:.0f}"
            cells.append(f"{m['SR']:.2f}±{m['SR_se']:.2f} / {sl}")
        svr = r[envs.VOXELMINE_TASKS[-1]]
        seeds = ",".join(map(str, r["seeds"])) if r["budget"] or r["n"] > 1 else "–"  # untrained: uniform's seeds
        lo, hi = r["env_steps"][0], r["env_steps"][-1]
        trained = "–" if not hi else f"{lo}" if lo == hi else f"{lo}–{hi}"
        out.append(f"| {r['label']} | {r['budget'] or '–'} | {trained} | {seeds} | " + " | ".join(cells)
                   + f" | {svr['SVR']:.2f}±{svr['SVR_se']:.2f} |")
    return "\n".join(out)


def eval_paths(runs):
    """Every evaluation JSON under the folder runs: rwm/<run>/eval_s<steps>.json (one per training budget),
    dreamer_lite/<run>/eval_s<steps>.json (eval.json in runs written before those), envs/voxelmine/*.json."""
    import glob
    paths = glob.glob(os.path.join(runs, "rwm", "*", "eval_s*.json"))
    for d in glob.glob(os.path.join(runs, "dreamer_lite", "*")):
        paths += glob.glob(os.path.join(d, "eval_s*.json")) or glob.glob(os.path.join(d, "eval.json"))
    return sorted(paths + glob.glob(os.path.join(runs, "envs", "voxelmine", "*.json")))


def load_evals(runs, eval_seed, episodes=None):
    """The evaluations under runs on worlds eval_seed.. (with `episodes` episodes; None: any number).
    -> (evals, how many were skipped)."""
    evals, skipped = [], 0
    for path in eval_paths(runs):
        with open(path) as f:
            e = json.load(f)
        if e.get("seeds", [None])[0] == eval_seed and episodes in (None, e.get("episodes")):
            evals.append(e)
        else:
            skipped += 1
    return evals, skipped


def table_main(argv=None):
    p = argparse.ArgumentParser(prog="python rwm.py table",
                                description="RWM Table 1 (SR / SL per task and SVR, mean ± s.e. over training "
                                            "seeds) from the run folders' evaluations.")
    p.add_argument("--runs", default="runs", help="folder holding rwm/, dreamer_lite/ and envs/voxelmine/")
    p.add_argument("--eval-seed", type=int, default=envs.EVAL_WORLDS_START, help="first evaluation world")
    p.add_argument("--episodes", type=int, default=200, help="evaluation episodes (worlds) per run")
    p.add_argument("--out", default="", help="also write the markdown table to this file")
    args = p.parse_args(argv)
    evals, skipped = load_evals(args.runs, args.eval_seed, args.episodes)
    if not evals:
        raise SystemExit(f"no evaluations on worlds {args.eval_seed}.. ({args.episodes} episodes) under {args.runs}")
    md = table_markdown(table_rows(evals))
    print(f"Table 1, worlds {args.eval_seed:,}..{args.eval_seed + args.episodes - 1:,}, SR / SL per task, SVR "
          f"(mean ± s.e.; one run: binomial s.e.); {len(evals)} evaluations, {skipped} on other worlds skipped\n")
    print(md)
    if args.out:
        with open(args.out, "w") as f:
            f.write(md + "\n")
    return md


def figure4_points(evals):
    """The paper's Figure 4 (SVR over training) as points: per trained row of table_rows (RWM and flat
    dreamer_lite), SVR mean ± s.e. over training seeds at each budget; the untrained rows (uniform or greedy
    choice, scripted, random) as one level each. -> ({label: [(budget, SVR, s.e., runs, episodes)]},
    {label: SVR})."""
    curves, levels = collections.defaultdict(list), {}
    for r in table_rows(evals):
        svr = r[envs.VOXELMINE_TASKS[-1]]
        if r["budget"]:
            curves[r["label"]].append((r["budget"], svr["SVR"], svr["SVR_se"], r["n"], r["episodes"]))
        else:
            levels[r["label"]] = svr["SVR"]
    return {k: sorted(v) for k, v in curves.items()}, levels


def figure4_main(argv=None):
    p = argparse.ArgumentParser(prog="python rwm.py figure4",
                                description="The paper's Figure 4: SVR (alive at the end of an evaluation episode) "
                                            "against training env steps, mean ± s.e. over training seeds, from the "
                                            "run folders' evaluations at each budget: a curve per agent trained to "
                                            "two or more budgets, scripted and random as reference lines.")
    p.add_argument("--runs", default="runs", help="folder holding rwm/, dreamer_lite/ and envs/voxelmine/")
    p.add_argument("--eval-seed", type=int, default=envs.EVAL_WORLDS_START, help="first evaluation world")
    p.add_argument("--out", default="figure4.png", help="the figure's path")
    args = p.parse_args(argv)
    curves, levels = figure4_points(load_evals(args.runs, args.eval_seed)[0])
    if not curves:
        raise SystemExit(f"no evaluations of trained agents on worlds {args.eval_seed}.. under {args.runs}")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4.8))
    for label, pts in curves.items():  # every point is printed; rows trained to one budget only are not drawn
        print(label + ": " + ", ".join(f"{x:,} steps {y:.2f}±{e:.2f} ({k} runs, {m} worlds)"
                                       for x, y, e, k, m in pts))
        if len(pts) > 1:
            b, svr, se, n, ep = map(np.array, zip(*pts))
            ax.errorbar(b, svr, yerr=se, marker="o", capsize=3, label=label)
    for label, svr in levels.items():  # of the untrained rows, the two reference agents are drawn
        print(f"{label} (untrained): {svr:.2f}")
        if label in ("scripted", "random"):
            ax.axhline(svr, ls="--", lw=0.8, color="k" if label == "scripted" else "grey", label=f"{label} (untrained)")
    ax.set(xscale="log", xlabel="training env steps", ylabel="SVR (alive at the end of the episode)", ylim=(0, 1.02),
           title="SVR over training, mean ± s.e. over training seeds")
    fig.legend(fontsize=7, loc="lower center", ncol=2)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    fig.savefig(args.out, dpi=110)
    plt.close(fig)
    print(f"wrote {args.out}")
    return curves, levels


def plot_graph(con, graph, macros, slot, path, title=""):
    """Top-down figure of the embodied graph over the known map (ROI frame, x right, z up): per
    column the highest known block at or below head height, the reachable region S_t, frontier
    (white circles) and digband (magenta squares) nodes with marker size by band, star and kNN edges, the
    agent, the chosen macro-action's node and target (red), and a key of the map's colours."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch
    S, c = con.cfg.S, con.cfg.S // 2
    g = con.roi.grid[:, :c + 2, :]                                        # (S, c + 2, S)
    solid = (g != envs.AIR) & (g != envs.UNKNOWN)
    top = c + 1 - np.argmax(solid[:, ::-1, :], axis=1)                   # (S, S) highest such y
    img = envs.PALETTE[np.take_along_axis(g, top[:, None, :], 1)[:, 0]] / 255.0
    img *= np.clip(1.0 - 0.06 * (c - top), 0.3, 1.0)[..., None]          # darker = deeper
    img[~solid.any(1)] = 0.0                                             # nothing known: black
    fig, ax = plt.subplots(figsize=(6.2, 5), dpi=80)
    ax.imshow(img.transpose(1, 0, 2), origin="lower")
    overlay = np.zeros((S, S, 4))
    overlay[con.reachable.any(1).T] = (0.2, 1.0, 0.2, 0.3)               # S_t, any height
    ax.imshow(overlay, origin="lower")
    xy = graph.centroid[:, [0, 2]] + c                                    # (N, 2) ROI (x, z)
    for (s, d), kind in zip(graph.edge_index[graph.edge_mask], graph.edge_feat[graph.edge_mask][:, 0]):
        ax.plot(*xy[[s, d]].T, color="0.8" if kind else "0.3", lw=0.5, zorder=1)
    for t, col, mk in ((FRONTIER, "white", "o"), (DIGBAND, "magenta", "s")):
        sel = graph.node_mask & (graph.node_type == t)
        ax.scatter(*xy[sel].T, s=12 + 14 * graph.band[sel], c=col, marker=mk, edgecolors="k", lw=0.3,
                   zorder=2, label=("frontier", "digband")[t - 1])
    ax.scatter([c], [c], marker="^", c="red", s=60, zorder=3, label="agent")
    if slot is not None and macros.valid[slot]:
        tgt = macros.target[slot] - con.roi.origin
        ax.scatter(*xy[macros.node[slot]], s=220, facecolors="none", edgecolors="red", lw=1.5, zorder=3)
        ax.scatter([tgt[0]], [tgt[2]], marker="*", c="red", s=120, zorder=4, label="chosen target")
    ax.set(xlim=(-0.5, S - 0.5), ylim=(-0.5, S - 0.5), xticks=[], yticks=[], title=title)
    key = [Patch(color=(0.2, 1.0, 0.2, 0.3), label="reachable S_t")] + [
        Patch(color=envs.PALETTE[b] / 255, label=envs.BLOCK_NAMES[b]) for b in (envs.WATER, envs.LAVA, envs.STONE,
                                                                            envs.DIRT, envs.GRASS)]
    handles = ax.get_legend_handles_labels()[0] + key + [Patch(color="k", label="unknown")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=6, frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def stitch_gif(run_dir, fps=2):
    """graph_*.png of the run folder -> graph.gif (envs.save_gif)."""
    import glob
    from PIL import Image
    pngs = sorted(glob.glob(os.path.join(run_dir, "graph_*.png")))
    if pngs:
        frames = [np.asarray(Image.open(p).convert("RGB")) for p in pngs]
        envs.save_gif(frames, os.path.join(run_dir, "graph.gif"), fps)


# -- probes (ours, not in the paper): what the learned levels learned (python rwm.py probe RUN_DIR) -----
DIRECTIONS = ("ahead", "behind", "right", "left", "vertical")


def direction_of(macro_enc):
    """(N, 9) MACRO_ENC rows -> (N,) index into DIRECTIONS of the target's bearing in the agent's frame;
    "vertical": straight above or below (forward = right = 0), where turning leaves the encoding unchanged."""
    fwd, right = macro_enc[:, MACRO_ENC.index("forward")], macro_enc[:, MACRO_ENC.index("right")]
    side = np.where(right > 0, 2, 3)
    flat = np.where(np.abs(fwd) >= np.abs(right), np.where(fwd > 0, 0, 1), side)
    return np.where((fwd == 0) & (right == 0), 4, flat)


def newest_sequences(replay, rows, T):
    """(rows // T, T) indices of a dreamer_lite.Replay's newest rows // T * T steps, in the order they were
    stored, cut into sequences of T."""
    m = rows // T * T
    return ((replay.ptr - m + np.arange(m)) % replay.capacity).reshape(-1, T)


@torch.no_grad()
def probe_low_level(learner, rows=16000, T=64):
    """On the last `rows` replay steps of a LowLevelLearner: how well the latent keeps the macro (mean
    |error| of its reconstruction per MACRO_ENC entry, beside predicting each entry's mean), how well the
    reward head predicts the macro reward (correlation), and the actor's mean action probabilities by
    macro type and target bearing (DIRECTIONS). -> dict."""
    D, rep, agent = learner.replay.data, learner.replay, learner.agent
    if min(rows, rep.size) < T:
        raise ValueError(f"the replay holds {rep.size} steps; probing needs rows >= T = {T} of them")
    idx = newest_sequences(rep, min(rows, rep.size), T)
    feat = []
    for chunk in np.array_split(idx, max(1, len(idx) // 16)):
        b = dreamer_lite.to_torch({k: v[chunk][:, :, 0] for k, v in D.items()}, learner.space, agent.device)
        states, _, _ = agent.wm.rssm.observe(agent.wm.encoder(b["obs"]), b["action"], b["is_first"])
        feat.append(agent.wm.rssm.feat(states).reshape(T * len(chunk), -1))
    feat, flat = torch.cat(feat), idx.reshape(-1)  # (S*T, F), (S*T,)
    enc, r, first = D["obs/macro"][flat, 0].astype(float), D["reward"][flat, 0], D["is_first"][flat, 0] > 0
    rec = agent.wm.decoder.predict(feat)["macro"].double().cpu().numpy()  # (S*T, 9), as enc
    r_hat = agent.wm.twohot.mean(agent.wm.reward(feat)).cpu().numpy()  # (S*T,), as r
    probs = agent.actor.probs(feat).double().cpu().numpy()  # (S*T, A)
    out = {"rows": len(flat), "macro_error": dict(zip(MACRO_ENC, np.abs(rec - enc).mean(0).round(3).tolist())),
           "macro_error_of_mean": dict(zip(MACRO_ENC, np.abs(enc - enc.mean(0)).mean(0).round(3).tolist())),
           "reward_corr": round(float(np.corrcoef(r_hat[~first], r[~first])[0, 1]), 3), "actor": {}}
    bearing = direction_of(enc)
    for kind in ("frontier", "digband"):
        col = MACRO_ENC.index(f"is_{kind}")
        for d, name in enumerate(DIRECTIONS):
            sel = (enc[:, col] > 0.5) & (bearing == d)
            if sel.sum():
                out["actor"][f"{kind}_{name}"] = {"rows": int(sel.sum()), **dict(zip(
                    envs.VOXELMINE_ACTIONS, probs[sel].mean(0).round(3).tolist()))}
    return out


@torch.no_grad()
def probe_high_level(hl, replay, T=16):
    """What a learned high level learned, on its own replay: per kind of the macro-action behind each step
    (a_{t-1}'s candidate: frontier or dig band, and its band), how many steps and how many were rewarded, the
    mean realised reward r_t (the env reward summed over that macro) against the reward head's r̂_t, and the
    actor's probability of picking that kind at the step against the kind's share of the valid candidates.
    -> dict."""
    D = replay.data
    if replay.size < T:
        raise ValueError(f"the high-level replay holds {replay.size} steps; probing needs T = {T}")
    idx = newest_sequences(replay, replay.size, T)
    r_hat, probs = [], []
    for chunk in np.array_split(idx, max(1, len(idx) // 16)):
        b = to_batch({k: v[chunk][:, :, 0] for k, v in D.items()})
        states, _, _ = hl.wm.rssm.observe(hl.wm.encoder(b["obs"]), b["action"], b["is_first"])
        feat = hl.wm.rssm.feat(states).reshape(chunk.size, -1)  # (S*T, F)
        r_hat.append(hl.wm.twohot.mean(hl.wm.reward(feat)))
        attrs, valid = b["obs"]["attrs"], b["obs"]["valid"]
        probs.append(hl.actor.probs(feat, attrs.reshape(chunk.size, *attrs.shape[2:]),
                                    valid.reshape(chunk.size, -1)))
    flat = idx.reshape(-1)
    r_hat, p = torch.cat(r_hat).double().numpy(), torch.cat(probs).double().numpy()  # (N,), (N, M)
    r, first = D["reward"][flat, 0], D["is_first"][flat, 0] > 0
    prev, cand = D["action"][flat, 0], D["obs/attrs"][flat, 0].astype(float)  # (N, 15) symlog, (N, M, 15)
    valid = D["obs/valid"][flat, 0].astype(bool)  # (N, M)
    col = {k: MACRO_ATTRS.index(k) for k in ("is_frontier", "is_digband") + BANDS}
    out = {"steps": int((~first).sum()), "rewarded": int((r[~first] != 0).sum()),
           "reward_corr": (round(float(np.corrcoef(r_hat[~first], r[~first])[0, 1]), 3)
                           if r[~first].std() > 0 else None), "kinds": {}}  # None: no reward to predict
    for kind in ("frontier", "digband"):
        for band in BANDS:
            behind = ~first & (prev[:, col[f"is_{kind}"]] > 0) & (prev[:, col[band]] > 0)
            of_kind = valid & (cand[..., col[f"is_{kind}"]] > 0.5) & (cand[..., col[band]] > 0.5)  # (N, M)
            if behind.sum() or of_kind.any():
                out["kinds"][f"{kind}_{band}"] = {
                    "steps": int(behind.sum()), "rewarded": int((r[behind] != 0).sum()),
                    "r": round(float(r[behind].mean()), 4) if behind.any() else None,
                    "r_hat": round(float(r_hat[behind].mean()), 4) if behind.any() else None,
                    "p_pick": round(float((p * of_kind).sum(1).mean()), 3),
                    "share_of_candidates": round(float((of_kind.sum(1) / np.maximum(valid.sum(1), 1)).mean()), 3)}
    return out


def probe_main(argv):
    p = argparse.ArgumentParser(prog="python rwm.py probe", description="What a run's learned parts learned, "
                                "on their own replay. Learned low level: the macro's reconstruction error, the "
                                "reward head's correlation, the actor's action probabilities by target bearing. "
                                "Learned high level: per kind of macro-action, realised against predicted reward "
                                "and how often the actor picks it against its share of the candidates.")
    p.add_argument("run_dir", help="a run folder of `rwm.py --chooser learned` or `--low-level learned` (reads "
                   "config.json, checkpoint.pt)")
    p.add_argument("--rows", type=int, default=16000, help="last replay steps to probe (low level)")
    p.add_argument("--part", choices=("high", "low"), help="probe only this level (default: each learned one)")
    args = p.parse_args(argv)
    with open(os.path.join(args.run_dir, "config.json")) as f:
        saved = json.load(f)  # may hold settings that are no longer flags: those keep their values here
    cfg = Config(**{k: v for k, v in saved.items() if k in {f.name for f in dataclasses.fields(Config)}})
    if cfg.low_level != "learned" and cfg.chooser != "learned":
        p.error(f"{args.run_dir} ran the {cfg.chooser} chooser and the {cfg.low_level} low level; probe needs "
                f"--chooser learned or --low-level learned")
    ck, out = torch.load(os.path.join(args.run_dir, "checkpoint.pt"), weights_only=False), {}
    torch.manual_seed(cfg.seed)  # the posterior latents are sampled: a probe repeats exactly
    try:
        if cfg.chooser == "learned" and args.part != "low":
            hl, hls = HighLevel(cfg, 2 * GraphConfig.H_b * GraphConfig.K), HighLevelSteps(REPLAY_SIZE, None)
            hl.load_state_dict(ck["hl"])
            hls.replay.load_state_dict(ck["replay"])
            out["high_level"] = probe_high_level(hl, hls.replay)
        if cfg.low_level == "learned" and args.part != "high":
            learner = LowLevelLearner(envs.VoxelMineEnv().observation_space, cfg, cfg.seed)
            learner.load_state_dict(ck["low"])
            out["low_level"] = probe_low_level(learner, args.rows)
    except ValueError as e:
        p.error(str(e))
    print(json.dumps(out, indent=1))
    return out


# == main ======================================================================================
def parse_config(argv=None):
    """argparse from the Config fields (one --flag each, help from the field); bad values exit with
    a clear argparse error."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(Config):
        flag = "--" + f.name.replace("_", "-")
        h = f"{f.metadata['help']} (default: {f.default})".replace("%", "%%")
        if f.type in ("bool", bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default, help=h)
        else:
            kind = {"int": int, "float": float, "str": str}[getattr(f.type, "__name__", f.type)]
            p.add_argument(flag, type=kind, default=f.default, help=h,
                           choices={"chooser": CHOOSERS, "frontier": FRONTIERS, "low_level": LOW_LEVELS,
                                    "ll_view": LL_VIEWS}.get(f.name))
    cfg = Config(**vars(p.parse_args(argv)))
    try:
        validate(cfg)
    except ValueError as e:
        p.error(str(e))
    return cfg


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["table"]:
        return table_main(argv[1:])
    if argv[:1] == ["figure4"]:
        return figure4_main(argv[1:])
    if argv[:1] == ["probe"]:
        return probe_main(argv[1:])
    torch.set_num_threads(1)  # small models; a second thread only slows a busy 2-core machine
    cfg = parse_config(argv)
    out = train(cfg)
    if "eval" in out:
        ev = out["eval"]
        print(f"eval ({ev['episodes']} episodes, seeds {ev['seeds'][0]}-{ev['seeds'][1]}, "
              f"{ev['wall_s']:.0f} s):")
        for task, m in ev["table1"].items():
            print(f"  {task:8s} SR {m['SR']:.2f}  SL {m['SL']:.0f}  SVR {m['SVR']:.2f}")
    print(f"run folder: {out['run_dir']}")


if __name__ == "__main__":
    main()

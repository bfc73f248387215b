"""Tests of rwm.py's dynamic embodied graph constructor (RWM paper 3.1.1, Eq. 6-10) and
graph-guided macro-action generator (3.1.2, Eq. 11) on small hand-made grids, against plain-loop
references."""
import ast
import collections
import importlib.util
import inspect
import subprocess
import sys
import time

import numpy as np
import pytest

import rwm

# a tiny block table of our own: ids 0 air, 1 water, 2 lava, 3 stone, 4 bedrock, 5 unknown
AIR, WATER, LAVA, STONE, BEDROCK, UNK = range(6)
SEM = np.array([rwm.SEM_AIR, rwm.SEM_LIQUID, rwm.SEM_LIQUID, rwm.SEM_DIGGABLE,
                rwm.SEM_UNBREAKABLE, rwm.SEM_UNKNOWN])
N6_MOVES = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]


def masks_of(grid):
    return rwm.semantic_masks(grid, SEM)


def inside(p, shape):
    return all(0 <= p[i] < shape[i] for i in range(3))


def terrain(rng, S=11, holes=0.1):
    """Random hilly grid: stone under a height map with one-block steps and random 1-2 block
    jumps, a few floating stone cells (ceilings), some water."""
    g = np.full((S, S, S), AIR, np.uint8)
    h = rng.integers(2, 5, size=(S, S))
    for x in range(S):
        for z in range(S):
            g[x, :h[x, z], z] = STONE
    g[(rng.random(g.shape) < holes) & (g == AIR)] = STONE
    g[(rng.random(g.shape) < 0.03)] = WATER
    g[:, 0, :] = BEDROCK
    return g


# -- Eq. 6 -----------------------------------------------------------------------------------------
def test_walkable_eq6_matches_formula_and_hand_cells():
    rng = np.random.default_rng(0)
    g = rng.choice([AIR, AIR, WATER, STONE, BEDROCK, UNK], size=(6, 7, 5)).astype(np.uint8)
    m = masks_of(g)
    walk = rwm.walkable(m["air"], m["solid"])
    ref = np.zeros_like(walk)
    for x, y, z in np.ndindex(g.shape):
        if 1 <= y < g.shape[1] - 1:  # Eq. 6 needs the cells above and below inside the grid
            ref[x, y, z] = m["air"][x, y, z] and m["air"][x, y + 1, z] and m["solid"][x, y - 1, z]
    assert np.array_equal(walk, ref)
    # hand-made column: stone floor, three air cells -> only the feet cell on the floor is walkable
    col = np.array([[[STONE], [AIR], [AIR], [AIR]]], np.uint8).reshape(1, 4, 1)
    m = masks_of(col)
    assert rwm.walkable(m["air"], m["solid"])[0, :, 0].tolist() == [False, True, False, False]
    # water below or an unknown head cell is not walkable
    for column in ([WATER, AIR, AIR], [STONE, AIR, UNK]):
        m = masks_of(np.array(column, np.uint8).reshape(1, 3, 1))
        assert not rwm.walkable(m["air"], m["solid"])[0, 1, 0]


# -- Eq. 7 -----------------------------------------------------------------------------------------
def bfs_depths(walk, air, start, step_moves):
    """Reference: BFS over walkable cells by 6-moves (+ one-block steps needing head room)."""
    depth = {start: 0}
    queue = collections.deque([start])
    while queue:
        p = queue.popleft()
        nbrs = [tuple(np.add(p, d)) for d in N6_MOVES]
        if step_moves:
            x, y, z = p
            for dx, dz in rwm.H4:
                room_here, room_there = (x, y + 2, z), (x + dx, y + 1, z + dz)
                if inside(room_here, air.shape) and air[room_here]:  # step up: room above p's head
                    nbrs.append((x + dx, y + 1, z + dz))
                if inside(room_there, air.shape) and air[room_there]:  # step down onto q: room above q's head
                    nbrs.append((x + dx, y - 1, z + dz))
        for q in nbrs:
            if inside(q, walk.shape) and walk[q] and q not in depth:
                depth[q] = depth[p] + 1
                queue.append(q)
    return depth


@pytest.mark.parametrize("step_moves", [True, False])
def test_reachable_eq7_equals_bfs_closure(step_moves):
    rng = np.random.default_rng(1)
    checked = 0
    for trial in range(25):
        g = terrain(rng)
        m = masks_of(g)
        walk = rwm.walkable(m["air"], m["solid"])
        cells = np.argwhere(walk)
        start = tuple(cells[rng.integers(len(cells))])
        depth = bfs_depths(walk, m["air"], start, step_moves)
        seed = np.zeros_like(walk)
        seed[start] = True
        radius = max(depth.values())
        # radius <= T: S_t is the whole BFS closure
        closure = np.zeros_like(walk)
        closure[tuple(np.array(list(depth)).T)] = True
        got = rwm.reachable(seed, walk, m["air"], T=radius + 1, step_moves=step_moves)
        assert np.array_equal(got, closure)
        # radius > T: exactly the cells at most T moves away
        if radius >= 2:
            T = radius // 2
            near = np.zeros_like(walk)
            near[tuple(np.array([p for p, d in depth.items() if d <= T]).T)] = True
            assert np.array_equal(rwm.reachable(seed, walk, m["air"], T=T, step_moves=step_moves), near)
            checked += 1
    assert checked > 5


def test_step_moves_link_floor_levels_but_literal_n6_does_not():
    g = np.full((5, 6, 3), AIR, np.uint8)
    g[:, 0, :] = STONE
    g[3:, 1, :] = STONE  # a one-block ledge at x >= 3
    m = masks_of(g)
    walk = rwm.walkable(m["air"], m["solid"])
    seed = np.zeros_like(walk)
    seed[0, 1, 1] = True
    with_steps = rwm.reachable(seed, walk, m["air"], T=10, step_moves=True)
    literal = rwm.reachable(seed, walk, m["air"], T=10, step_moves=False)
    assert with_steps[4, 2, 1] and not literal[4, 2, 1]
    assert literal[2, 1, 1] and literal.sum() == 9  # the lower floor x in 0..2, z in 0..2
    g[3, 3, 1] = STONE  # no head room above the lower cell's head: the step at z=1 is closed
    g[2, 3, :] = STONE
    m = masks_of(g)
    blocked = rwm.reachable(seed, rwm.walkable(m["air"], m["solid"]), m["air"], T=10)
    assert not blocked[3:, 2, :].any()


# -- Eq. 8, 9 --------------------------------------------------------------------------------------
def n6_ref(a):
    out = a.copy()
    for p in np.argwhere(a):
        for d in N6_MOVES:
            q = tuple(p + d)
            if inside(q, a.shape):
                out[q] = True
    return out


def test_frontier_eq8_and_digband_eq9_match_formulas():
    rng = np.random.default_rng(2)
    for _ in range(10):
        g = terrain(rng, S=9)
        g[rng.random(g.shape) < 0.05] = BEDROCK
        m = masks_of(g)
        walk = rwm.walkable(m["air"], m["solid"])
        seed = np.zeros_like(walk)
        seed[tuple(np.argwhere(walk)[0])] = True
        S_t = rwm.reachable(seed, walk, m["air"], T=20)
        assert np.array_equal(rwm.frontier_mask(m["solid"], S_t), n6_ref(m["unb"] | m["dig"]) & S_t)
        assert np.array_equal(rwm.digband_mask(S_t, m["dig"]), n6_ref(S_t) & m["dig"])


def test_digband_hand_made_excludes_bedrock_and_far_rock():
    g = np.full((3, 5, 3), AIR, np.uint8)
    g[:, :2, :] = STONE
    g[0, 1, 1] = BEDROCK
    g[2, 2, 2] = STONE  # a block standing on the floor: its top is a one-block step up
    m = masks_of(g)
    walk = rwm.walkable(m["air"], m["solid"])
    seed = np.zeros_like(walk)
    seed[1, 2, 1] = True
    S_t = rwm.reachable(seed, walk, m["air"], T=5)
    assert S_t.sum() == 9 and S_t[2, 3, 2] and not S_t[2, 2, 2]
    dig = rwm.digband_mask(S_t, m["dig"])
    assert dig[2, 2, 2] and dig[1, 1, 1] and not dig[0, 1, 1]  # bedrock is unbreakable
    assert not dig[2, 1, 2]  # under the block: touches no reachable cell
    assert not dig[:, 0, :].any()  # the lower rock layer touches no reachable cell
    assert dig.sum() == 9 - 2 + 1  # floor layer minus bedrock and the covered cell, plus the block


# -- connected components --------------------------------------------------------------------------
def bfs_labels(mask, group):
    lab = np.zeros(mask.shape, np.int64)
    n = 0
    H, W = mask.shape
    for s in zip(*np.nonzero(mask)):
        if lab[s]:
            continue
        n += 1
        lab[s] = n
        queue = [s]
        while queue:
            i, j = queue.pop()
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if 0 <= a < H and 0 <= b < W and mask[a, b] and not lab[a, b] \
                            and group[a, b] == group[i, j]:
                        lab[a, b] = n
                        queue.append((a, b))
    return lab, n


def same_partition(a, b):
    if not np.array_equal(a > 0, b > 0):
        return False
    pairs = set(zip(a[a > 0].tolist(), b[b > 0].tolist()))
    return len(pairs) == len(np.unique(a[a > 0])) == len(np.unique(b[b > 0]))


def test_connected_components_equal_bfs_labelling_on_random_masks():
    rng = np.random.default_rng(3)
    sectors = rwm.sector_map(15, 8)
    for trial in range(30):
        mask = rng.random((15, 15)) < rng.uniform(0.2, 0.7)
        group = sectors if trial % 2 else np.zeros((15, 15), np.int64)
        lab, n = rwm.connected_components(mask, group=group if trial % 2 else None)
        ref, n_ref = bfs_labels(mask, group)
        assert n == n_ref and same_partition(lab, ref)
        assert set(np.unique(lab)) == set(range(n + 1)) - ({0} if mask.all() else set())
    # a batch of maps is labelled independently with labels unique across the batch
    masks = rng.random((3, 15, 15)) < 0.5
    lab, n = rwm.connected_components(masks)
    assert n == sum(bfs_labels(mk, np.zeros((15, 15)))[1] for mk in masks)
    assert not set(np.unique(lab[0])[1:]) & set(np.unique(lab[1])[1:])


def test_sector_map_splits_bearings_evenly():
    sec = rwm.sector_map(33, 8)
    counts = np.bincount(sec.ravel(), minlength=8)
    assert counts.min() >= 130 and counts.max() <= 140  # 1089 columns over 8 sectors
    assert sec[16 + 10, 16 + 1] != sec[16 - 10, 16 + 1]  # +x and -x bearings differ
    assert list(rwm.band_of_dy(np.array([-3, -2, -1, 0, 1, 2, 5]), (-1, 2))) == [0, 0, 1, 1, 1, 2, 2]


# -- node attributes (Eq. 10) ----------------------------------------------------------------------
def room(S=9):
    """Floor at dy = -1, open two-tall layer, unknown above; a 2-high stone wall at x = 6 (dx = +2)
    for every z, a lava cell in the rock at ROI (0, 2, 0)."""
    g = np.full((S, S, S), UNK, np.uint8)
    g[:, :4, :] = STONE
    g[:, 4:6, :] = AIR
    g[6, 4:6, :] = STONE
    g[0, 2, 0] = LAVA
    return g


def room_reach():
    """room(), its masks and the reachable set S_t from the agent's cell (Eq. 6-7, T large)."""
    g = room()
    m = masks_of(g)
    walk = rwm.walkable(m["air"], m["solid"])
    seed = np.zeros_like(walk)
    seed[4, 4, 4] = True
    return g, m, rwm.reachable(seed, walk, m["air"], T=20)


def test_node_attributes_on_hand_made_room():
    cfg = rwm.GraphConfig(S=9, H_b=1)
    g, m, S_t = room_reach()
    assert S_t.sum() == 54 and S_t[:6, 4, :].all()  # x <= 5 behind the wall
    fr, dig = rwm.frontier_mask(m["solid"], S_t), rwm.digband_mask(S_t, m["dig"])
    nodes = rwm.graph_nodes(fr, dig, S_t, m["unknown"], g == LAVA, cfg)
    assert list(nodes["type"]) in ([rwm.FRONTIER, rwm.DIGBAND], [rwm.DIGBAND, rwm.FRONTIER])
    f, d = [int(np.flatnonzero(nodes["type"] == t)[0]) for t in (rwm.FRONTIER, rwm.DIGBAND)]
    # frontier = the 6 x 9 reachable floor; contact = faces on the ROI border: 9 (x=0) + 2 * 6 (z)
    assert nodes["area"][f] == 54 and nodes["volume"][f] == 54 and nodes["contact"][f] == 21
    np.testing.assert_allclose(nodes["centroid"][f], [-1.5, 0.0, 0.0])
    assert nodes["dist"][f] == pytest.approx(1.5) and nodes["band"][f] == 1
    t = nodes["target"][f]
    assert fr[tuple(t)] and np.abs(t - (nodes["centroid"][f] + 4)).sum() == pytest.approx(0.5)
    assert nodes["lava_dist"][f] == pytest.approx(np.linalg.norm(t - [0, 2, 0]))
    # digband = floor under S_t (54 cells at dy=-1) + wall face x=6, dy=0 (9): one level component
    assert nodes["area"][d] == 63 and nodes["volume"][d] == 63 and nodes["contact"][d] == 63
    np.testing.assert_allclose(nodes["centroid"][d], [-1.0, -54 / 63, 0.0], atol=1e-12)
    assert nodes["dist"][d] == pytest.approx(np.hypot(1.0, 54 / 63))
    assert dig[tuple(nodes["target"][d])]
    # Eq. 10 features of the assembled graph
    graph = rwm.assemble_graph(nodes, origin=np.array([100, 0, 50]), cfg=cfg)
    row = graph.node_feat[graph.node_type == rwm.FRONTIER][0]
    assert graph.node_feat[0].tolist() == [1, 0, 0, 0, 0, 0, 0, 0, 0]
    assert row[:3].tolist() == [0, 1, 0] and row[3] == pytest.approx(np.log(55)) and row[4] == 21
    assert row[5:9] == pytest.approx([-1.5, 0.0, 1.5, 0.0])
    assert graph.target[0].tolist() == [104, 4, 54]  # the agent's feet in world cells


def test_sectors_split_components_and_keep_area():
    cfg = rwm.GraphConfig(S=9, H_b=4)
    g, m, S_t = room_reach()
    nodes = rwm.graph_nodes(rwm.frontier_mask(m["solid"], S_t), rwm.digband_mask(S_t, m["dig"]),
                            S_t, m["unknown"], g == LAVA, cfg)
    f = nodes["type"] == rwm.FRONTIER
    assert f.sum() == 4 and nodes["area"][f].sum() == 54
    assert sorted(nodes["sector"][f]) == [0, 1, 2, 3]


# -- embodied graph (Section 2) --------------------------------------------------------------------
def fake_nodes(types, sectors, contact, volume, xyz, lava=None):
    n = len(types)
    cen = np.asarray(xyz, float)
    return {"type": np.asarray(types), "band": np.ones(n, np.int64), "sector": np.asarray(sectors),
            "area": np.asarray(volume, float), "volume": np.asarray(volume, float),
            "contact": np.asarray(contact, float), "centroid": cen,
            "dist": np.sqrt((cen ** 2).sum(1)), "target": np.zeros((n, 3), np.int64) + 4,
            "lava_dist": np.full(n, np.inf) if lava is None else np.asarray(lava, float)}


def test_graph_star_and_knn_edges_padding_and_node_cap():
    cfg = rwm.GraphConfig(S=9, N_max=5, knn_k=2)
    xyz = [[1, 0, 0], [2, 0, 0], [3, 0, 0], [10, 0, 0], [0, 0, 6], [0, 0, 5.5]]
    graph = rwm.assemble_graph(fake_nodes([1] * 6, [0] * 6, [1] * 6, [1] * 6, xyz),
                               origin=np.zeros(3, np.int64), cfg=cfg)
    assert graph.node_feat.shape == (5, 9) and graph.edge_index.shape == (4 * 3, 2)
    assert graph.node_mask.tolist() == [True] * 5  # agent + the 4 nearest of 6 components
    assert sorted(graph.dist[1:].tolist()) == [1, 2, 3, 5.5]
    e = graph.edge_index[graph.edge_mask]
    star = graph.edge_feat[graph.edge_mask][:, 0] == 1
    assert sorted(e[star, 1].tolist()) == [1, 2, 3, 4] and (e[star, 0] == 0).all()
    knn = e[~star]
    assert len(knn) == 4 * 2 and (knn[:, 0] != knn[:, 1]).all() and (knn > 0).all()
    cen = graph.centroid
    for src, dst in knn:  # each kNN source is among the 2 nearest other nodes of its destination
        others = [j for j in range(1, 5) if j != dst]
        near = sorted(others, key=lambda j: np.linalg.norm(cen[j] - cen[dst]))[:2]
        assert src in near
    np.testing.assert_allclose(graph.edge_feat[graph.edge_mask][:, 2],
                               np.linalg.norm(cen[e[:, 0]] - cen[e[:, 1]], axis=1), rtol=1e-6)
    empty = rwm.assemble_graph(fake_nodes([], [], [], [], np.zeros((0, 3))), np.zeros(3, np.int64), cfg)
    assert empty.node_mask.sum() == 1 and not empty.edge_mask.any()


# -- Eq. 11 and top-K --------------------------------------------------------------------------------
def test_availability_score_eq11_hand_made():
    cfg = rwm.GraphConfig(alpha_fc=1.0, alpha_fv=2.0, alpha_fd=0.5, alpha_dc=3.0, alpha_dv=0.25,
                          alpha_dd=1.0, alpha_dy=4.0, alpha_risk=2.0, risk_radius=3.0)
    s = rwm.availability_score(np.array([rwm.FRONTIER, rwm.DIGBAND, rwm.DIGBAND, rwm.FRONTIER]),
                               c=np.array([1.0, 1.0, 1.0, 0.0]), v=np.array([2.0, 2.0, 2.0, 0.0]),
                               d=np.array([4.0, 4.0, 4.0, 0.0]), dy_down=np.array([5.0, 0.0, 2.0, 0.0]),
                               lava_dist=np.array([np.inf, np.inf, np.inf, 3.0]), cfg=cfg)
    assert s[0] == pytest.approx(1 + 4 - 2)         # frontier ignores the downward term
    assert s[1] == pytest.approx(3 + 0.5 - 4)
    assert s[2] == pytest.approx(3 + 0.5 - 4 + 8)   # alpha_dy * d_y rewards digging down
    assert s[3] == pytest.approx(-2 * np.exp(-1))   # risk: -alpha_risk * exp(-d_lava / rho)


def test_top_k_per_type_and_sector_ordered_with_padding():
    cfg = rwm.GraphConfig(S=9, H_b=2, K=2, N_max=16, alpha_fd=0.0, alpha_dd=0.0, alpha_dy=0.0,
                          alpha_fv=0.0, alpha_dv=0.0)
    contact = [1, 5, 3, 2, 7, 4, 0]  # scores = log1p(contact) (alpha_c = 1 and 0.5)
    types = [1, 1, 1, 1, 2, 2, 1]
    sectors = [0, 0, 0, 0, 1, 1, 1]
    lava = [np.inf] * 6 + [0.0]      # the last node sits on lava
    xyz = np.arange(21, dtype=float).reshape(7, 3) / 10 + 1
    graph = rwm.assemble_graph(fake_nodes(types, sectors, contact, [1] * 7, xyz, lava),
                               np.zeros(3, np.int64), cfg)
    ma = rwm.generate_macro_actions(graph, cfg)
    assert ma.valid.shape == (2 * 2 * 2,) and ma.attrs.shape == (8, len(rwm.MACRO_ATTRS))
    slot = lambda t, s, r: ((t - 1) * cfg.H_b + s) * cfg.K + r
    contact_of = lambda i: graph.contact[ma.node[i]]
    # frontier x sector 0: contacts 1, 5, 3, 2 -> top-2 are 5 then 3
    assert ma.valid[slot(1, 0, 0)] and ma.valid[slot(1, 0, 1)]
    assert contact_of(slot(1, 0, 0)) == 5 and contact_of(slot(1, 0, 1)) == 3
    # frontier x sector 1: one node only -> one valid slot, one padded
    assert ma.valid[slot(1, 1, 0)] and not ma.valid[slot(1, 1, 1)]
    # digband x sector 0: none; digband x sector 1: 7 then 4
    assert not ma.valid[slot(2, 0, 0)] and not ma.valid[slot(2, 0, 1)]
    assert contact_of(slot(2, 1, 0)) == 7 and contact_of(slot(2, 1, 1)) == 4
    assert ma.valid.sum() == 5
    assert ma.score[slot(2, 1, 0)] == pytest.approx(0.5 * np.log1p(7))
    assert ma.score[slot(1, 1, 0)] == pytest.approx(np.log1p(0) - 2.0)  # on lava: risk alpha_risk
    for t in (1, 2):
        for s in (0, 1):
            sc = ma.score[[slot(t, s, r) for r in range(2)]]
            assert sc[0] >= sc[1]
    assert (ma.node[~ma.valid] == -1).all() and np.isneginf(ma.score[~ma.valid]).all()
    assert (ma.attrs[~ma.valid] == 0).all() and (ma.type[ma.valid] == graph.node_type[ma.node[ma.valid]]).all()
    assert (ma.attrs[ma.valid, -1] == ma.score[ma.valid]).all()


# -- ROI fusion and the online constructor (3.1.1) ---------------------------------------------------
def test_roi_recentres_keeps_memory_and_unknown_does_not_overwrite():
    roi = rwm.RoiMap(7, SEM)
    assert roi.unknown_id == UNK and (roi.grid == UNK).all()
    cube = np.full((3, 3, 3), STONE, np.uint8)
    cube[1, 1, 1] = AIR
    roi.update(cube, (10, 20, 30))
    assert (roi.grid[2:5, 2:5, 2:5] == cube).all() and (roi.grid[:2] == UNK).all()
    before = roi.grid.copy()
    unknown_cube = np.full((3, 3, 3), UNK, np.uint8)
    delta = roi.update(unknown_cube, (11, 20, 29))  # move +x, -z; see nothing new
    assert delta.tolist() == [1, 0, -1] and roi.origin.tolist() == [11 - 3, 20 - 3, 29 - 3]
    assert np.array_equal(roi.grid[:-1, :, 1:], before[1:, :, :-1])  # shifted, memory kept
    assert (roi.grid[-1] == UNK).all() and (roi.grid[:, :, 0] == UNK).all()  # new cells unknown
    assert roi.grid[3 - 1, 3, 3 + 1] == AIR  # the old agent cell, at world (10, 20, 30)
    cube2 = unknown_cube.copy()
    cube2[2, 1, 1] = BEDROCK
    roi.update(cube2, (11, 20, 29))
    assert roi.grid[4, 3, 3] == BEDROCK and roi.grid[3 - 1, 3, 3 + 1] == AIR
    roi.update(unknown_cube, (50, 20, 29))  # a jump farther than S forgets everything
    assert (roi.grid == UNK).all()


def test_constructor_keeps_reachable_memory_while_walking_a_corridor():
    world = np.full((20, 8, 5), STONE, np.uint8)
    world[1:19, 3:5, 2] = AIR  # a corridor along x, floor at y = 2
    world[18, 2, 2] = LAVA
    cfg = rwm.GraphConfig(S=15, T=4)
    gc = rwm.EmbodiedGraphConstructor(cfg, SEM, hazard_ids=(LAVA,))

    def cube(x):
        return world[x - 1:x + 2, 2:5, 1:4]  # radius-1 cube around feet (x, 3, 2)

    for x in range(2, 8):
        graph = gc.update(cube(x), (x, 3, 2))
    c = cfg.S // 2  # the ROI now spans world x = 0..14
    # every corridor cell seen so far (x = 1..8) is still reachable, though only x 6..8 is in view
    got = sorted(int(i) + 7 - c for i in np.flatnonzero(gc.reachable[:, c, c]))
    assert got == list(range(1, 9)) and gc.reachable.sum() == 8
    assert np.array_equal(rwm.frontier_mask(gc.masks["solid"], gc.reachable), gc.reachable)  # Eq. 8 printed
    fr = sorted(int(i) + 7 - c for i in np.flatnonzero(gc.frontier[:, c, c]))
    assert fr == [1, 8] and gc.frontier.sum() == 2  # default: the two ends, next to never-seen x = 0, 9
    assert graph.node_mask.sum() > 1 and (graph.node_type[graph.node_mask][1:] > 0).all()
    assert np.isinf(graph.lava_dist[graph.node_mask]).all()  # lava at x=18 never seen
    ma = rwm.generate_macro_actions(graph, cfg)
    assert ma.valid.any()
    fr = ma.valid & (ma.type == rwm.FRONTIER)
    dg = ma.valid & (ma.type == rwm.DIGBAND)
    assert fr.any() and dg.any()
    t = ma.target[fr]  # frontier targets: corridor feet cells, in world coordinates
    assert (t[:, 1] == 3).all() and (t[:, 2] == 2).all() and ((t[:, 0] >= 1) & (t[:, 0] <= 8)).all()
    assert (world[tuple(ma.target[dg].T)] == STONE).all()  # digband targets: rock next to S_t
    gc.reset()
    assert not gc.reachable.any() and (gc.roi.grid == UNK).all()


# -- copyable core ---------------------------------------------------------------------------------
GRAPH_CONSTANTS = ("SEM_AIR", "SEM_LIQUID", "SEM_DIGGABLE", "SEM_UNBREAKABLE", "SEM_UNKNOWN", "AGENT",
                   "FRONTIER", "DIGBAND", "FRONTIERS", "H4", "_OFFSETS_3x3")
GRAPH_CODE = ("GraphConfig", "_slices", "shift", "_or_shifted", "n6", "face_count", "RoiMap", "semantic_masks",
              "walkable", "reachable", "connected_to", "frontier_mask", "frontier_unknown_mask", "digband_mask",
              "band_of_dy", "sector_map", "connected_components", "EmbodiedGraph", "graph_nodes",
              "_node_features", "assemble_graph", "EmbodiedGraphConstructor", "availability_score",
              "MacroActions", "generate_macro_actions")


def test_graph_functions_copy_out_alone_and_give_the_same_graph(tmp_path):
    """The graph constructor (Eq. 6-10) and the macro-action generator (Eq. 11), copied by source into
    a module that imports only numpy, dataclasses and functools, build the same graph and candidates."""
    src = "import dataclasses\nimport functools\n\nimport numpy as np\n\n"
    src += "\n".join(f"{k} = {getattr(rwm, k)!r}" for k in GRAPH_CONSTANTS) + "\n\n\n"
    src += "\n\n".join(inspect.getsource(getattr(rwm, k)) for k in GRAPH_CODE)
    tree = ast.parse(src)
    imported = {a.name for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom)) for a in n.names}
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    assert imported == {"dataclasses", "functools", "numpy"} and not names & {"envs", "rwm", "dreamer_lite", "torch"}
    path = tmp_path / "graph_core.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("graph_core", path)
    core = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(core)
    world = np.full((20, 8, 7), STONE, np.uint8)  # a corridor along x with a side room and lava
    world[1:19, 3:5, 3] = AIR
    world[5:8, 3:6, 1:6] = AIR
    world[12, 2, 4] = LAVA
    out = []
    for mod in (core, rwm):
        cfg = mod.GraphConfig(S=15, T=4)
        gc = mod.EmbodiedGraphConstructor(cfg, SEM, hazard_ids=(LAVA,))
        for x in range(2, 14):
            graph = gc.update(world[x - 2:x + 3, 1:6, 1:6], (x, 3, 3))  # radius-2 cube around the feet
        out.append((graph, mod.generate_macro_actions(graph, cfg)))
    (g_copy, m_copy), (g, m) = out
    assert g.node_mask.sum() > 3 and m.valid.sum() > 2
    for a, b in ((g_copy, g), (m_copy, m)):
        for k, v in vars(b).items():
            np.testing.assert_array_equal(getattr(a, k), v, err_msg=k)


# -- benchmark ---------------------------------------------------------------------------------------
@pytest.mark.bench
def test_bench_constructor_time_per_step():
    """Constructor + macro-action generator per step at the default S on a synthetic cave world."""
    rng = np.random.default_rng(0)
    W, H = 48, 32
    world = np.full((W, H, W), STONE, np.uint8)
    xs = np.arange(W)
    height = (18 + 3 * np.sin(xs / 5)[:, None] + 2 * np.cos(xs / 7)[None, :]).astype(int)
    world[np.arange(H)[None, :, None] >= height[:, None, :]] = AIR
    world[(rng.random(world.shape) < 0.15) & (np.arange(H)[None, :, None] < 16)] = AIR
    world[:, :2, :] = BEDROCK
    world[(world == AIR) & (np.arange(H)[None, :, None] < 5)] = LAVA
    cfg = rwm.GraphConfig()
    gc = rwm.EmbodiedGraphConstructor(cfg, SEM, hazard_ids=(LAVA,))
    pad = np.pad(world, 4, constant_values=UNK)
    times, nodes = [], []
    for step in range(200):
        x, z = 8 + step % 32, 8 + (step // 32) * 4
        pos = (x, int(height[x, z]), z)
        cube = pad[x:x + 9, pos[1]:pos[1] + 9, z:z + 9]  # radius 4 around pos (pad offset 4)
        t0 = time.perf_counter()
        graph = gc.update(cube, pos)
        rwm.generate_macro_actions(graph, cfg)
        times.append(time.perf_counter() - t0)
        nodes.append(graph.node_mask.sum())
    ms = 1000 * np.median(times)
    print(f"\nconstructor + generator, S={cfg.S}: median {ms:.2f} ms, mean {1000 * np.mean(times):.2f} ms "
          f"per step, {np.mean(nodes):.1f} nodes (2 shared cores: pessimistic)")
    assert ms < 20

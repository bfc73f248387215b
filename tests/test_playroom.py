"""PlayroomEnv: gymnasium API, geometry, behaviour signatures, rendering, determinism, bad input."""
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs import ANIMATE, N_SLOTS, OBS_DIM, PlayroomEnv, validation_set


def run(env, steps, seed=0, action=None):
    """Step `env` with random (or fixed) actions; return true positions (T, N_SLOTS, 2) and infos."""
    rng = np.random.default_rng(seed)
    pos, infos = [], []
    for _ in range(steps):
        a = int(rng.integers(9)) if action is None else action
        _, _, _, _, info = env.step(a)
        pos.append(info["true_pos"])
        infos.append(info)
    return np.array(pos), infos


@pytest.mark.parametrize("obs_mode", ["oracle", "rgb"])
@pytest.mark.parametrize("stochastic", [False, True])
@pytest.mark.parametrize("world", ["mixture", "noise"])
@pytest.mark.parametrize("animate", ANIMATE)
def test_check_env(world, animate, stochastic, obs_mode):
    env = gym.make("Playroom-v0", world=world, animate=animate, stochastic=stochastic, obs_mode=obs_mode,
                   render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=0)
    assert obs.shape == ((OBS_DIM,) if obs_mode == "oracle" else (64, 64, 3))
    assert env.render().shape == (128, 256, 3)


def test_layout_and_groups():
    env = PlayroomEnv("mixture", "chasing")
    assert env.quadrant_behaviors == ("static", "periodic", "noise", "chasing")
    assert env.groups == [[0], [2], [4], [6, 7]]
    assert env.group_animate == [False, False, False, True]
    env = PlayroomEnv("noise", "reaching")
    assert env.quadrant_behaviors == ("noise", "noise", "noise", "reaching")
    assert env.groups == [[0], [2], [4], [6]]
    obs, _ = env.reset(seed=0)
    absent = ~env.slot_present
    assert np.all(obs[:2 * N_SLOTS].reshape(N_SLOTS, 2)[absent] == 0) and np.all(obs[2 * N_SLOTS:3 * N_SLOTS][absent] == 0)


def reference_visible(env, g):
    """Visibility from the geometry alone, every slot tested: centre in the FOV, not occluded."""
    m = np.zeros(N_SLOTS, bool)
    for s in env.slot_list:
        x, z = env.pos[s]
        bearing = math.degrees(math.atan2(z, x))
        m[s] = abs((bearing - g + 180) % 360 - 180) <= envs.FOV_DEG / 2 and not any(
            envs._segment_hits_polygon(x, z, poly) for poly in env.occluders)
    return m


def test_at_most_one_behaviour_in_view():
    """Sweep every gaze angle (0.5 deg) over random agent placements anywhere in the play areas."""
    rng = np.random.default_rng(0)
    for animate in ANIMATE:
        env = PlayroomEnv("mixture", animate)
        env.reset(seed=1)
        for _ in range(40):
            for s in env.slot_list:
                c = env.areas[env.slot_quadrant[s]].c
                env.pos[s] = [c[0] + rng.uniform(-envs.INNER, envs.INNER), c[1] + rng.uniform(-envs.INNER, envs.INNER)]
            for g in np.arange(0.0, 360.0, 0.5):
                ref = reference_visible(env, g)
                assert len(set(env.slot_quadrant[ref])) <= 1, (animate, g, env.pos)
                assert np.array_equal(np.array(env.visible(g), bool), ref)  # the env's shortcut loses nothing


def test_static_never_moves():
    for stochastic in (False, True):
        env = PlayroomEnv("mixture", "chasing", stochastic)
        env.reset(seed=3)
        pos, _ = run(env, 300)
        assert np.abs(pos[:, 0] - pos[0, 0]).max() < 1e-9


def test_periodic_returns_after_one_period():
    env = PlayroomEnv("mixture", "chasing")
    env.reset(seed=0)
    pos, _ = run(env, 200)
    p = pos[:, 2]  # periodic's slot
    period = 40
    assert np.abs(p[period:] - p[:-period]).max() < 1e-6
    assert np.linalg.norm(p[period // 2] - p[0]) > 1.5  # it did move: opposite side of a 1 m circle


@pytest.mark.parametrize("animate", ANIMATE)
def test_inanimate_behaviours_are_the_same_in_both_variants(animate):
    """Only the animate behaviours have stochastic variants (Section 3): static and periodic follow the
    same path in both, and noise keeps its 0.15 m step (the shared RNG makes its draws differ)."""
    runs = []
    for stochastic in (False, True):
        env = PlayroomEnv("mixture", animate, stochastic)
        env.reset(seed=4)
        runs.append(run(env, 400)[0])
    assert np.array_equal(runs[0][:, 0], runs[1][:, 0]) and np.abs(runs[0][:, 2] - runs[1][:, 2]).max() < 1e-9
    for pos in runs:
        step = np.diff(pos[:, 4], axis=0)  # noise's slot
        assert 0.12 < step.std() < 0.18


def test_noise_increments_uncorrelated():
    env = PlayroomEnv("noise", "chasing")
    env.reset(seed=0)
    pos, _ = run(env, 4000)
    for s in (0, 2, 4):
        d = np.diff(pos[:, s], axis=0)  # (T, 2) increments
        for axis in range(2):
            r = np.corrcoef(d[:-1, axis], d[1:, axis])[0, 1]
            # clipping at the walls induces a small negative correlation; white noise has |r| ~ 0
            assert abs(r) < 0.2, (s, axis, r)
        assert d.std() > 0.05


@pytest.mark.parametrize("stochastic", [False, True])
def test_chaser_closes_in_until_contact(stochastic):
    env = PlayroomEnv("mixture", "chasing", stochastic)
    env.reset(seed=0)
    beh = env.behaviors[3]
    dist, paused = [], []
    for _ in range(1500):
        paused.append(beh.pause > 0)
        env.step(0)
        p = env.true_pos
        dist.append(np.linalg.norm(p[6] - p[7]))
    dist, paused = np.array(dist), np.array(paused[1:])
    chasing = ~paused & (dist[:-1] > beh.CONTACT)
    assert np.mean(np.diff(dist)[chasing]) < -0.01  # distance shrinks while the chaser runs
    assert beh.tags >= 5  # and it catches the runner again and again
    assert dist.min() < 2 * envs.AGENT_R + 0.06  # contact (physics keeps them from overlapping)
    assert dist.min() > 2 * envs.AGENT_R - 0.1  # discrete-time contacts overlap a few cm at most


@pytest.mark.parametrize("stochastic", [False, True])
def test_reaching_touches_every_object_in_turn(stochastic):
    env = PlayroomEnv("mixture", "reaching", stochastic)
    env.reset(seed=0)
    beh = env.behaviors[3]
    order = []
    for _ in range(1500):
        before, p = beh.target, env.true_pos[6]
        env.step(0)
        if beh.target != before:  # it was touching `before` at the start of this step
            assert np.linalg.norm(p - np.array(beh.aux[before])) <= beh.TOUCH + 0.02
            order.append(before)
    assert len(order) >= 9 and set(order) == {0, 1, 2}
    if not stochastic:
        assert all((b - a) % 3 == 1 for a, b in zip(order, order[1:]))
    assert all(a != b for a, b in zip(order, order[1:]))


def look(env, quadrant: int) -> None:
    """Point the gaze at a quadrant's centre without a step (the behaviours react on the next step)."""
    env.gaze_deg = envs.Area(quadrant).bearing_deg


@pytest.mark.parametrize("stochastic", [False, True])
def test_peekaboo_comes_out_when_looked_at(stochastic):
    """Fully out (past the occluder's edge, arc > 1) only while watched; back within a few steps of the
    gaze leaving; and in view for most of a held gaze (its game hides it now and then)."""
    env = PlayroomEnv("mixture", "peekaboo", stochastic)
    env.reset(seed=0)
    beh = env.behaviors[3]
    out_gazed, out_not = [], []
    rng = np.random.default_rng(0)
    for t in range(3000):
        env.step(int(rng.integers(1, 9)) if rng.random() < 0.15 else 0)  # dwell, then look elsewhere
        (out_gazed if env.gazed == 3 else out_not).append(beh.progress > 1.0)
    assert len(out_gazed) > 100 and len(out_not) > 100
    assert np.mean(out_gazed) > 0.5 and np.mean(out_not) < 0.1
    look(env, 3)
    seen = [env.step(0)[0] is not None and env.visible()[6] for _ in range(30)]
    assert np.mean(seen) > 0.65  # a held gaze sees it most of the time
    look(env, 1)
    for _ in range(8):  # 0.3 m/step at least: from out (arc 2) back past the edge in <= 8 steps
        env.step(0)
    assert beh.progress <= 1.0


@pytest.mark.parametrize("stochastic", [False, True])
def test_peekaboo_plays_while_watched(stochastic):
    """A held gaze keeps the game going: out, back into hiding, out again, every ~15 steps, round the
    other side each time (deterministic) or a random side (stochastic)."""
    env = PlayroomEnv("mixture", "peekaboo", stochastic)
    env.reset(seed=0)
    look(env, 3)
    beh, seen, sides = env.behaviors[3], [], []
    for _ in range(90):
        env.step(0)
        seen.append(env.visible()[6])
        sides.append(beh.side)
    emerges = np.flatnonzero(np.diff(seen) > 0) + 1  # hidden -> in view, while watched all along
    assert 4 <= len(emerges) <= 8 and np.all(np.diff(emerges) >= 10)
    switched = np.diff(np.array(sides)[emerges]) != 0  # the side of each emergence against the last
    if not stochastic:
        assert switched.all() and len(set(np.diff(emerges))) == 1  # alternating, one fixed rhythm
    else:
        assert 0 < switched.sum() < len(switched)  # random sides: some switches, some repeats


@pytest.mark.parametrize("stochastic", [False, True])
def test_peekaboo_peeks_out_while_unwatched(stochastic):
    """While the gaze is elsewhere it hides behind the occluder but peeks past the edge now and then:
    a glance at its quadrant sees it some of the time (deterministic: one peek every 10 steps)."""
    env = PlayroomEnv("mixture", "peekaboo", stochastic)
    env.reset(seed=0, options={"gaze_deg": 135.0})
    seen = []
    for _ in range(300):
        env.step(0)  # watching quadrant 1
        look(env, 3)
        seen.append(env.visible()[6])  # what a glance at quadrant 3 would see now
        look(env, 1)
    seen = np.array(seen)
    assert 0.1 < seen.mean() < 0.6  # sometimes, not always
    starts = np.flatnonzero(np.diff(seen) > 0)  # the steps where a peek becomes visible
    assert len(starts) >= 15
    if not stochastic:
        assert set(np.diff(starts)[1:]) == {10}  # (the first peek starts at reset)


def test_peekaboo_hidden_behind_occluder():
    env = PlayroomEnv("mixture", "peekaboo")
    env.reset(seed=0, options={"gaze_deg": 135.0})  # looking at quadrant 1: agent hides between peeks
    for _ in range(30):
        env.step(0)
        if env.behaviors[3].progress == 0.0:
            break
    look(env, 3)  # look straight at it without giving it time to react
    assert env.visible()[6] == 0.0  # in the FOV but behind the occluder
    assert max(env.step(0)[0] is not None and env.visible()[6] for _ in range(10)) == 1.0  # it came out


@pytest.mark.parametrize("stochastic", [False, True])
def test_mimic_copies_leader_at_lag(stochastic):
    env = PlayroomEnv("mixture", "mimicry", stochastic)
    env.reset(seed=0)
    beh = env.behaviors[3]
    pos, _ = run(env, 2000, action=0)
    to_local = np.array([beh.area.u, beh.area.w]).T  # world offset @ to_local -> (r, t)
    lead = np.diff(pos[:, 6] @ to_local, axis=0)  # (T, 2) leader velocity, local coordinates
    mimic = np.diff(pos[:, 7] @ to_local, axis=0) * np.array([1.0, -1.0])  # mirrored back
    L = beh.LAG

    def corr(lag):
        a, b = (lead[:-lag], mimic[lag:]) if lag else (lead, mimic)
        return np.corrcoef(a.ravel(), b.ravel())[0, 1]

    assert corr(L) > 0.95
    assert corr(L) > corr(0) + (0.2 if stochastic else 0.01)


def test_mask_agrees_with_picture():
    rng = np.random.default_rng(0)
    for animate in ANIMATE:
        env = PlayroomEnv("mixture", animate, obs_mode="rgb")
        env.reset(seed=0)
        seen = unseen = 0
        for _ in range(300):
            img, _, _, _, info = env.step(int(rng.integers(9)))
            background, _ = env.renderer._static(env.gaze_deg)
            differs = np.any(img != (background * 255).astype(np.uint8), axis=2)  # (64, 64)
            if not info["visible"].any():
                assert not differs.any()  # nothing in view: no sphere pixels at all
                unseen += 1
                continue
            seen += 1
            g = math.radians(env.gaze_deg)
            fwd, right = np.array([math.cos(g), math.sin(g)]), np.array([math.sin(g), -math.cos(g)])
            for s in np.flatnonzero(info["visible"]):
                t = info["true_pos"][s] @ fwd
                uc = 31.5 + env.renderer.FOCAL * (info["true_pos"][s] @ right) / t
                vc = 31.5 + env.renderer.FOCAL * (envs.CAM_H - envs.AGENT_R) / t
                rho = env.renderer.FOCAL * envs.AGENT_R / t
                vv, uu = np.mgrid[0:64, 0:64]
                disc = (uu - uc) ** 2 + (vv - vc) ** 2 <= rho ** 2
                assert (differs & disc).any(), (animate, s)  # a visible agent covers pixels
        assert seen > 20 and unseen > 20


def test_same_seed_same_trajectory():
    def rollout(seed):
        env = gym.make("Playroom-v0", world="mixture", animate="chasing", stochastic=True)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        _, infos = run(env, 1000, seed=seed)
        return np.array(out), np.array([i["true_pos"] for i in infos]), [i["visible_behavior"] for i in infos]

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]
    assert not np.array_equal(a[1], c[1])


def test_agents_stay_in_their_play_areas():
    for animate in ANIMATE:
        for stochastic in (False, True):
            env = PlayroomEnv("mixture", animate, stochastic)
            env.reset(seed=0)
            pos, _ = run(env, 20000 if stochastic else 3000, seed=1)
            for s in env.slot_list:
                c = np.array(env.areas[env.slot_quadrant[s]].c)
                assert np.abs(pos[:, s] - c).max() <= envs.INNER + 0.02, (animate, stochastic, s)


def test_validation_set():
    for behavior in envs.BEHAVIORS:
        v = validation_set(behavior, n=3, seed=0, T=30)
        assert v["obs"].shape == (3, 31, OBS_DIM) and v["actions"].shape == (3, 30)
        again = validation_set(behavior, n=3, seed=0, T=30)
        assert np.array_equal(v["obs"], again["obs"])
        assert not np.array_equal(v["obs"], validation_set(behavior, n=3, seed=1, T=30)["obs"])
        q = v["quadrant"]
        m = v["obs"][:, :, 2 * N_SLOTS + 2 * q]  # mask of the group's first slot
        if behavior == "peekaboo":
            assert set(np.unique(v["actions"])) == {0, 7, 8}
        else:
            assert np.all(v["actions"] == 0) and m.mean() > 0.99  # gaze fixed on the behaviour
    aux = validation_set("reaching", n=2, seed=0)["obs"][:, 0, 3 * N_SLOTS:-2]
    default = PlayroomEnv().default_aux.ravel() / envs.ROOM_HALF
    assert not np.allclose(aux[0], default) and not np.allclose(aux[0], aux[1])  # objects moved


def test_validation_gazes_are_on_the_agents_lattice_with_the_whole_area_in_view():
    """Every validation observation's gaze is one the agent's gaze takes (a multiple of 12 deg, as reset and
    the actions make it), and from each quadrant's validation gaze every point of its play area is in view."""
    for behavior in envs.BEHAVIORS:
        v = validation_set(behavior, n=3, seed=0, T=30)
        gaze = np.degrees(np.arctan2(v["obs"][..., -1], v["obs"][..., -2]))  # x_ego = (cos, sin)
        steps = gaze / envs.GAZE_LATTICE_DEG
        assert np.abs(steps - np.round(steps)).max() < 1e-3, behavior
    env = PlayroomEnv()
    env.reset(seed=0)
    assert all(env.reset(seed=s)[1]["gaze_deg"] % envs.GAZE_LATTICE_DEG == 0 for s in range(20))  # reset's lattice
    for k in range(4):
        g = envs.lattice_gaze(envs.Area(k).bearing_deg)
        assert g % envs.GAZE_LATTICE_DEG == 0 and abs((g - envs.Area(k).bearing_deg + 180) % 360 - 180) == pytest.approx(3.0)
        c = envs.Area(k).c
        for dx in np.linspace(-envs.INNER, envs.INNER, 9):
            for dz in np.linspace(-envs.INNER, envs.INNER, 9):
                bearing = math.degrees(math.atan2(c[1] + dz, c[0] + dx))
                assert abs((bearing - g + 180) % 360 - 180) <= envs.FOV_DEG / 2 - 5, (k, dx, dz)  # 5 deg to spare
        assert envs.gazed_quadrant(g) == k


@pytest.mark.parametrize("stochastic", [False, True])
def test_peekaboo_validation_trajectories_differ_from_their_start(stochastic):
    """No two of the n peekaboo validation trajectories agree on what their component sees (its agent's positions
    and mask) over their first 6 observations; each is still watched, left, watched again."""
    n, N = 8, envs.N_SLOTS
    v = validation_set("peekaboo", stochastic, n=n, seed=10_000, T=40)
    seen = np.concatenate([v["obs"][:, :6, 12:14], v["obs"][:, :6, 2 * N + 6:2 * N + 7]], -1).reshape(n, -1)  # slot 6
    assert len({row.tobytes() for row in seen}) == n
    for acts in v["actions"]:
        assert acts[0] == 0 and list(acts[acts != 0]) == [7, 8]  # watched from the start, left (+96), back (-96)


def test_peekaboo_deterministic_game_repeats_after_its_cycle():
    """Watched all along, the deterministic game's agent positions repeat after Peekaboo.GAME_CYCLE steps and
    after no shorter period (the validation cases start at distinct phases of it)."""
    env = PlayroomEnv("mixture", "peekaboo")
    env.reset(seed=0, options={"gaze_deg": envs.lattice_gaze(envs.Area(3).bearing_deg)})
    pos = np.array([env.step(0)[4]["true_pos"][6] for _ in range(4 * envs.Peekaboo.GAME_CYCLE)])
    C = envs.Peekaboo.GAME_CYCLE
    assert np.abs(pos[C:] - pos[:-C]).max() < 1e-6
    assert all(np.abs(pos[p:] - pos[:-p]).max() > 0.1 for p in range(1, C))


def test_bad_inputs_raise_value_error():
    with pytest.raises(ValueError, match="mixture"):
        PlayroomEnv(world="ocean")
    with pytest.raises(ValueError, match="peekaboo"):
        PlayroomEnv(animate="dancing")
    with pytest.raises(ValueError, match="oracle"):
        PlayroomEnv(obs_mode="depth")
    with pytest.raises(ValueError, match="True or False"):
        PlayroomEnv(stochastic="yes")
    with pytest.raises(ValueError, match="static"):
        validation_set("dancing")
    env = PlayroomEnv()
    env.reset(seed=0)
    for bad in (9, -1, 2.5, "a", None):
        with pytest.raises(ValueError, match="0..8"):
            env.step(bad)
    env.step(np.int64(3))  # numpy integers are fine


def test_gazed_quadrant_is_the_area_whose_centre_is_in_the_field_of_view():
    """One gaze-to-quadrant function (the env's attribute, its info and the analysis scripts use it):
    quadrant k exactly when the area's bearing 45 + 90 k is within FOV / 2 of the gaze, else -1."""
    for g in np.arange(0.0, 360.0, 0.5):
        want = [k for k in range(4) if abs((envs.Area(k).bearing_deg - g + 180) % 360 - 180) <= envs.FOV_DEG / 2]
        assert envs.gazed_quadrant(g) == (want[0] if want else -1), g
        dist = [abs((45 + 90 * k - g + 180) % 360 - 180) for k in range(4)]
        assert dist[envs.nearest_quadrant(g)] == min(dist), g  # ties (g = 90 j) go either way
    env = PlayroomEnv()
    env.reset(seed=0)
    assert env.gazed_quadrant(315.0) == 3 and env.gazed_quadrant(0.0) == -1
    assert env.gazed == envs.gazed_quadrant(env.gaze_deg)


def test_the_frame_figures_name_their_views_quadrants_and_colours(tmp_path):
    env = envs.PlayroomEnv("noise", "peekaboo", render_mode="rgb_array")
    env.reset(seed=0)
    texts = envs.save_playroom_figure(env, env.render(), str(tmp_path / "p.png"))
    assert [t for t in texts if t[:1].isdigit()] == ["0: noise", "1: noise", "2: noise", "3: peekaboo"]
    assert (tmp_path / "p.png").stat().st_size > 0
    vm = envs.VoxelMineEnv(render_mode="rgb_array")
    vm.reset(seed=0)
    texts = envs.save_voxelmine_figure(vm.render(), str(tmp_path / "v.png"))
    assert {"lava", "water", "diamond", "unknown", "agent"} <= set(texts)  # the known map's colour key

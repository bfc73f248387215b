"""Environments for the two papers, both gymnasium envs, numpy + pymunk only.

- PlayroomEnv ("Playroom-v0"): the 3D-projected room of *Active World Model Learning with Progress
  Curiosity* (Kim et al., ICML 2020, arXiv:2007.07853), Section 3 and Figure 1.
- VoxelMineEnv ("VoxelMine-v0"): the small Minecraft-like world of the RWM paper
  (*Embodied Graph: a Relational World Model*, Sections 3.1.1 and 4).

Run: python envs.py playroom     (random gaze: steps/s for both observation modes, a GIF)
     python envs.py voxelmine    (random and scripted miners: SR/SL/SVR, steps/s, a GIF)
"""
import argparse
import array
import collections
import json
import math
import numbers
import os
import sys
import time

import gymnasium as gym
import numpy as np
import pymunk
import pymunk.batch
from gymnasium import spaces

# =====================================================================================
# == Playroom (AWML paper, Section 3) =================================================
# =====================================================================================
#
# Seen from above the room is the (x, z) plane, the curious agent sits at the origin and
# looks along its gaze angle theta. Four square play areas, one per quadrant, centred on the
# diagonals at AREA_DIST from the origin, each hold one behaviour (one or two external agents,
# spheres) and three auxiliary objects (short cylinders at the area's corners).
#
# Geometry that guarantees "at most one behaviour in view" (Section 3): an area spans
# 2*atan-ish ~34 deg of bearing and neighbouring areas are ~56 deg apart, so a FOV of 50 deg
# can never hold agents of two areas at once (tests sweep every gaze angle to check it).

ROOM_HALF = 10.0  # walls at x, z = +-10 m; observations divide positions by this
AREA_DIST = 8.0  # distance of each play area's centre from the origin (m)
AREA_HALF = 1.75  # half side of a play area (m)
AGENT_R = 0.35  # external agents' sphere radius (m)
AUX_R, AUX_H = 0.2, 0.4  # auxiliary cylinders: radius, height (below the camera: never hide a sphere)
OCC_HALF_W, OCC_HALF_D, OCC_H = 0.6, 0.15, 1.2  # peekaboo occluder box (tangential, radial, height)
CAM_H = 1.0  # camera height above the floor (m)
FOV_DEG = 50.0  # horizontal (and vertical) field of view
IMG = 64  # first-person image side (pixels)
DT = 0.1  # physics time step per env step (s)
GAZE_STEPS_DEG = (0, 12, -12, 24, -24, 48, -48, 96, -96)  # Discrete(9): stay, +-12, +-24, +-48, +-96
GAZE_LATTICE_DEG = 12.0  # the gaze's lattice: reset draws a multiple of it, every action adds one
SLOTS_PER_AREA = 2  # fixed slot layout: quadrant k owns slots 2k, 2k+1 in every world
N_SLOTS = 4 * SLOTS_PER_AREA
N_AUX = 3  # auxiliary objects per quadrant
AUX_LOCAL = ((-1.25, -1.25), (1.25, -1.25), (1.25, 1.25))  # their (dx, dz) from the area centre
WALL_R = 0.25  # play-area walls: thick pymunk segments (no tunnelling), inner face at AREA_HALF - 0.05
INNER = AREA_HALF - 0.05 - AGENT_R  # agent centres stay within +-INNER of the area centre (per axis)

ANIMATE = ("reaching", "chasing", "peekaboo", "mimicry")
BEHAVIORS = ("static", "periodic", "noise") + ANIMATE
WORLDS = {  # behaviour of quadrant 0..3; the animate one always sits in quadrant 3
    "mixture": ("static", "periodic", "noise", "{animate}"),
    "noise": ("noise", "noise", "noise", "{animate}"),
}
OBS_MODES = ("oracle", "rgb")
AGENT_COLORS = np.array(  # per slot (quadrant-major), RGB 0..1
    [[0.9, 0.2, 0.2], [0.9, 0.6, 0.2], [0.2, 0.7, 0.3], [0.2, 0.8, 0.8],
     [0.3, 0.4, 0.95], [0.6, 0.3, 0.9], [0.95, 0.3, 0.7], [0.95, 0.85, 0.2]])


class Area:
    """A square play area: centre c, radial unit vector u (away from the origin), tangent w."""

    def __init__(self, quadrant):
        ang = math.radians(45.0 + 90.0 * quadrant)
        self.quadrant = quadrant
        self.bearing_deg = math.degrees(ang)
        self.u = (math.cos(ang), math.sin(ang))
        self.w = (-self.u[1], self.u[0])
        self.c = (AREA_DIST * self.u[0], AREA_DIST * self.u[1])

    def local(self, r, t):
        """World point at radial offset r and tangential offset t from the centre."""
        return (self.c[0] + r * self.u[0] + t * self.w[0], self.c[1] + r * self.u[1] + t * self.w[1])


def _toward(p, q, step):
    """The point `step` metres from p towards q (q itself if closer)."""
    dx, dz = q[0] - p[0], q[1] - p[1]
    d = math.hypot(dx, dz)
    if d <= step or d == 0.0:
        return q
    return (p[0] + dx * step / d, p[1] + dz * step / d)


# -- behaviours --------------------------------------------------------------------------------
# Each behaviour is a small program over its agents' positions: `reset()` gives start positions,
# `targets(pos, gazed)` the positions wanted after one step; the env turns targets into velocities
# for pymunk, so contacts (walls, objects, the other agent) are resolved by physics.


class Behavior:
    n_agents = 1
    animate = False

    def __init__(self, area, aux, stochastic, rng):
        self.area, self.aux, self.stochastic, self.rng = area, aux, stochastic, rng

    def uniform_point(self, margin=0.0):
        """A uniform random agent position in the area, `margin` from the walls, clear of objects."""
        cx, cz = self.area.c
        lim = INNER - margin
        while True:
            p = (cx + self.rng.uniform(-lim, lim), cz + self.rng.uniform(-lim, lim))
            if self.free(p, 0.05):
                return p

    def free(self, p, margin=0.0):
        """Is p inside the walls and clear of the auxiliary objects? (Fast random movers check this
        before moving: a 0.5 m jump could tunnel through a 0.2 m object in one physics step.)"""
        cx, cz = self.area.c
        if not (abs(p[0] - cx) <= INNER and abs(p[1] - cz) <= INNER):
            return False
        r2 = (AGENT_R + AUX_R + margin) ** 2
        return all((p[0] - ax) ** 2 + (p[1] - az) ** 2 > r2 for ax, az in self.aux)


class Static(Behavior):
    """An agent that never moves, at a random place per episode. Predictable: everything once seen
    (its position is the input)."""

    def reset(self):
        return [self.uniform_point(0.3)]

    def targets(self, pos, gazed):
        return pos


class Periodic(Behavior):
    """An agent on a circle of radius 1 m around the area centre at constant speed, period 40 steps
    from phase 0. Predictable: the whole future from two views (phase and direction)."""

    RADIUS, PERIOD = 1.0, 40.0

    def reset(self):
        self.t = 0
        return [self._at(0)]

    def _at(self, t):
        a = 2 * math.pi * t / self.PERIOD
        return self.area.local(self.RADIUS * math.cos(a), self.RADIUS * math.sin(a))

    def targets(self, pos, gazed):
        self.t += 1
        return [self._at(self.t)]


class Noise(Behavior):
    """White noise: the displacement is redrawn i.i.d. every step (Gaussian, 0.15 m per axis).
    Unpredictable beyond 'stays near where it was': no learner can beat the noise floor."""

    STD = 0.15

    def reset(self):
        return [self.uniform_point()]

    def targets(self, pos, gazed):
        for dx, dz in (self.STD * self.rng.standard_normal((8, 2))).tolist():  # first step that stays free
            p = (pos[0][0] + dx, pos[0][1] + dz)
            if self.free(p):
                return [p]
        return pos


class Reaching(Behavior):
    """Animate: goes to the quadrant's auxiliary objects one after another and touches each.
    Predictable: the next target from the object positions (x_aux) and the current heading.
    Deterministic: fixed order 0, 1, 2 and speed 0.1 m/step. Stochastic: the next object is drawn
    among the other two and each leg's speed in [0.06, 0.14] m/step."""

    animate = True
    TOUCH = AGENT_R + AUX_R + 0.02

    def reset(self):
        self.target, self.touches = 0, 0
        self.speed = 0.1
        return [self.uniform_point(0.4) if self.stochastic else self.area.c]

    def targets(self, pos, gazed):
        p, goal = pos[0], self.aux[self.target]
        d = math.hypot(goal[0] - p[0], goal[1] - p[1])
        if d <= self.TOUCH + 1e-3:  # touched: pick the next object
            self.touches += 1
            if self.stochastic:
                self.target = (self.target + int(self.rng.integers(1, N_AUX))) % N_AUX
                self.speed = self.rng.uniform(0.06, 0.14)
            else:
                self.target = (self.target + 1) % N_AUX
            goal = self.aux[self.target]
            d = math.hypot(goal[0] - p[0], goal[1] - p[1])
        return [_toward(p, goal, min(self.speed, max(d - self.TOUCH, 0.0)))]


class Chasing(Behavior):
    """Animate, two agents: a runner that moves on its own and a chaser that pursues it; on contact
    (a tag) the chaser pauses while the runner gets away. Predictable: the runner's path, the
    chaser's heading from both positions, the tag cycle. Deterministic: runner on a 0.9 m circle at
    0.08 m/step, chaser 0.11 m/step, 15-step pause. Stochastic: the runner's heading random-walks
    (turning back at the walls and away from the chaser on contact), chaser speed per episode in
    [0.09, 0.13] m/step, pause in [8, 20] steps."""

    n_agents = 2
    animate = True
    CONTACT = 2 * AGENT_R + 0.05
    RUN = 0.08

    def reset(self):
        self.t, self.pause, self.tags = 0, 0, 0
        self.heading = self.rng.uniform(0, 2 * math.pi)
        self.chaser_speed = self.rng.uniform(0.09, 0.13) if self.stochastic else 0.11
        runner = self.uniform_point() if self.stochastic else self.area.local(0.9, 0.0)
        chaser = self.uniform_point() if self.stochastic else self.area.local(-0.9, 0.0)
        return [runner, chaser]

    def _run(self, runner, chaser):
        """Stochastic runner: random-walk heading, turning back at walls and objects and away from the chaser."""
        self.heading += 0.4 * self.rng.standard_normal()
        d_now = math.hypot(runner[0] - chaser[0], runner[1] - chaser[1])
        for _ in range(3):
            nxt = (runner[0] + self.RUN * math.cos(self.heading), runner[1] + self.RUN * math.sin(self.heading))
            d_next = math.hypot(nxt[0] - chaser[0], nxt[1] - chaser[1])
            if not self.free(nxt):  # a wall or an object: head back towards the centre
                self.heading = math.atan2(self.area.c[1] - runner[1], self.area.c[0] - runner[0])
            elif d_next < self.CONTACT and d_next < d_now:  # into the chaser: head straight away
                self.heading = math.atan2(runner[1] - chaser[1], runner[0] - chaser[0])
            else:
                return nxt
        return runner

    def targets(self, pos, gazed):
        self.t += 1
        runner, chaser = pos
        if self.stochastic:
            nxt = self._run(runner, chaser)
        else:
            a = self.t * self.RUN / 0.9  # arc length / radius
            nxt = self.area.local(0.9 * math.cos(a), 0.9 * math.sin(a))
        d = math.hypot(runner[0] - chaser[0], runner[1] - chaser[1])
        if self.pause > 0:
            self.pause -= 1
            return [nxt, chaser]
        if d <= self.CONTACT:  # tag
            self.tags += 1
            self.pause = int(self.rng.integers(8, 21)) if self.stochastic else 15
            return [nxt, chaser]
        return [nxt, _toward(chaser, runner, min(self.chaser_speed, d - 2 * AGENT_R))]


class Peekaboo(Behavior):
    """Animate, contingent on the gaze: hides behind an occluder, peeks out past its edge now and then,
    and plays peekaboo while the gaze is on its quadrant: out towards the curious agent, a beat there,
    back into hiding, out again round the other side, for as long as it is watched; it hides when the
    gaze leaves. Its state depends on the learner's own actions (a in the model's input). The peeks are
    the sign of itself it gives to a short glance (without them no progress-driven learner ever finds
    it); staying is what brings it out and keeps the game going. Deterministic: a peek starts every 10
    steps (out to the occluder's edge, a step there, back), the gaze is answered at once, 0.4 m/step,
    3 steps out in the open, alternating sides. Stochastic: 6-14 steps between peeks, a random 0-2 step
    delay before each answer to the gaze, a random side per emergence, 2-4 steps in the open, speed in
    [0.3, 0.5] m/step."""

    animate = True
    HIDE, SIDE, OUT = (1.0, 0.0), (0.2, 0.95), (-0.8, 0.0)  # (radial, tangential) way points
    PEEK_EVERY, PEEK_OUT = 10, 4  # steps from one peek's start to the next; steps heading for the edge
    HOLD = 3  # steps out in the open before a watched peekaboo hides again
    GAME_CYCLE = 30  # deterministic, watched: 6 steps out, 4 there, 5 back, then the same round the other side

    def reset(self):
        self.progress, self.delay, self.was_gazed, self.side, self.speed = 0.0, 0, False, 1.0, 0.4
        self.heading, self.held, self.hold = 2.0, 0, self.HOLD  # the game's state while watched
        self.clock = 0  # steps since the last peek started (counted only while unwatched)
        self.period = self.PEEK_EVERY
        return [self.area.local(*self.HIDE)]

    def path_point(self, s):
        """Point at arc parameter s in [0, 2] on hide -> side (the occluder's edge) -> out."""
        (r0, t0), (r1, t1), (r2, t2) = self.HIDE, self.SIDE, self.OUT
        t1 *= self.side
        if s <= 1.0:
            return self.area.local(r0 + (r1 - r0) * s, t0 + (t1 - t0) * s)
        s -= 1.0
        return self.area.local(r1 + (r2 - r1) * s, t1 + (t2 - t1) * s)

    def goal(self, gazed):
        """Arc parameter the agent heads for: the game's (out or hiding) while watched, else the edge (1)
        during a peek's first PEEK_OUT steps and the hiding spot (0) otherwise."""
        if gazed:
            return self.game()
        self.clock += 1
        if self.clock >= self.period:  # a new peek
            self.clock = 0
            self.period = int(self.rng.integers(6, 15)) if self.stochastic else self.PEEK_EVERY
            if self.stochastic and self.progress == 0.0:
                self.side = 1.0 if self.rng.random() < 0.5 else -1.0
        return 1.0 if self.clock < self.PEEK_OUT else 0.0

    def game(self):
        """While watched: out (2), `hold` steps there, back into hiding (0), out again round the other side
        (stochastic: a random side and hold)."""
        if self.heading == 2.0 and self.progress >= 2.0:
            self.held += 1
            if self.held > self.hold:
                self.heading = 0.0
        elif self.heading == 0.0 and self.progress <= 0.0:
            self.heading, self.held = 2.0, 0
            self.side = (1.0 if self.rng.random() < 0.5 else -1.0) if self.stochastic else -self.side
            self.hold = int(self.rng.integers(2, 5)) if self.stochastic else self.HOLD
        return self.heading

    def targets(self, pos, gazed):
        if gazed != self.was_gazed:  # the gaze arrived or left: (maybe) wait, then answer
            self.was_gazed = gazed
            self.heading, self.held = 2.0, 0  # a new game starts by coming out
            if self.stochastic:
                self.delay = int(self.rng.integers(0, 3))
                self.speed = self.rng.uniform(0.3, 0.5)
                if gazed and self.progress == 0.0:
                    self.side = 1.0 if self.rng.random() < 0.5 else -1.0
        if self.delay > 0:
            self.delay -= 1
            return pos
        ds, goal = self.speed / 1.2, self.goal(gazed)  # each of the two path legs is ~1.2 m long
        self.progress = min(self.progress + ds, goal) if goal > self.progress else max(self.progress - ds, goal)
        return [self.path_point(self.progress)]


class Mimicry(Behavior):
    """Animate, two agents: a leader moves and a mimic copies its motion mirrored across the area's
    radial axis, LAG steps later. Predictable: the mimic's next LAG moves from the leader's past
    (a learner that sees both can predict the mimic exactly). Deterministic: leader on a Lissajous
    path. Stochastic: leader velocity is a random walk (Ornstein-Uhlenbeck) inside its half."""

    n_agents = 2
    animate = True
    LAG = 4

    def reset(self):
        self.t = 0
        self.phase = self.rng.uniform(0, 2 * math.pi) if self.stochastic else 0.0
        self.vel = (0.0, 0.0)
        leader = self._lissajous(0) if not self.stochastic else self.area.local(0.0, -0.8)
        self.history = [self._local(leader)] * (self.LAG + 1)  # leader (r, t), oldest first
        return [leader, self._mirror(self.history[0])]

    def _lissajous(self, t):
        return self.area.local(0.6 * math.sin(2 * math.pi * t / 37 + self.phase),
                               -0.8 + 0.4 * math.sin(2 * math.pi * t / 23))

    def _local(self, p):
        dx, dz = p[0] - self.area.c[0], p[1] - self.area.c[1]
        return (dx * self.area.u[0] + dz * self.area.u[1], dx * self.area.w[0] + dz * self.area.w[1])

    def _mirror(self, rt):
        return self.area.local(rt[0], -rt[1])

    def targets(self, pos, gazed):
        self.t += 1
        if self.stochastic:  # OU velocity in local coordinates, pulled back towards (0, -0.8)
            r, t = self._local(pos[0])
            vr = 0.8 * self.vel[0] - 0.05 * r + 0.03 * self.rng.standard_normal()
            vt = 0.8 * self.vel[1] - 0.05 * (t + 0.8) + 0.03 * self.rng.standard_normal()
            self.vel = (vr, vt)
            r, t = min(max(r + vr, -0.6), 0.6), min(max(t + vt, -1.2), -0.4)
            leader = self.area.local(r, t)
        else:
            leader = self._lissajous(self.t)
        self.history = self.history[1:] + [self._local(leader)]
        return [leader, self._mirror(self.history[0])]


BEHAVIOR_CLASSES = {"static": Static, "periodic": Periodic, "noise": Noise, "reaching": Reaching,
                    "chasing": Chasing, "peekaboo": Peekaboo, "mimicry": Mimicry}


# -- the environment -----------------------------------------------------------------------------


def _check_choice(name, value, allowed):
    if value not in allowed:
        raise ValueError(f"unknown {name} {value!r}; allowed: {', '.join(map(str, allowed))}")


def _angle_diff_deg(a, b):
    """Signed a - b wrapped to [-180, 180)."""
    return (a - b + 180.0) % 360.0 - 180.0


def nearest_quadrant(gaze_deg):
    """The quadrant k whose play area's bearing 45 + 90 k degrees is nearest the gaze (0..3)."""
    return int(round((gaze_deg - 45.0) / 90.0)) % 4


def lattice_gaze(deg):
    """The gaze angle nearest `deg` that the agent's gaze takes (a multiple of GAZE_LATTICE_DEG), in [0, 360)."""
    return GAZE_LATTICE_DEG * round(deg / GAZE_LATTICE_DEG) % 360.0


def gazed_quadrant(gaze_deg, fov_deg=FOV_DEG):
    """The quadrant whose play-area centre lies within the field of view of gaze_deg (-1 if none)."""
    k = nearest_quadrant(gaze_deg)
    return k if abs(_angle_diff_deg(45.0 + 90.0 * k, gaze_deg)) <= fov_deg / 2 else -1


class PlayroomEnv(gym.Env):
    """The AWML playroom (Section 3, Figure 1): a curious agent at the centre rotates its gaze.

    Actions, Discrete(9): 0 stay, 1/2 rotate +-12 deg, 3/4 +-24, 5/6 +-48, 7/8 +-96 (the gaze lives
    on the 12-degree lattice the actions span; it starts at a random lattice angle).

    Observation, obs_mode="oracle" (Section 5's encoding oracle), float32 vector of OBS_DIM = 50:
      x_ext = [c (N_SLOTS, 2) flattened, m (N_SLOTS,)]  positions / ROOM_HALF if in view else 0, mask
      x_aux = (4 * N_AUX, 2) flattened                  auxiliary object positions / ROOM_HALF
      x_ego = (cos theta, sin theta)
    Slot layout (fixed for every world): quadrant k owns slots 2k, 2k+1; a one-agent behaviour
    leaves its second slot empty (always 0, `slot_present` False). `groups[k]` (the paper's I_k)
    lists the present slots of quadrant k. An agent is in view (m = 1) when its centre is within
    the horizontal FOV and the segment from the eye to it does not cross an occluder.
    obs_mode="rgb": the (64, 64, 3) uint8 first-person view; exactly the in-view agents are drawn.

    Worlds: "mixture" puts static, periodic, noise, animate in quadrants 0..3; "noise" puts three
    noise behaviours in quadrants 0..2 and the animate one in quadrant 3.
    The task is continual (the paper's infinite-horizon meta-MDP): no termination, and truncation
    only after `max_steps` if given.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, world="mixture", animate="chasing", stochastic=False, obs_mode="oracle",
                 render_mode=None, max_steps=None):
        _check_choice("world", world, tuple(WORLDS))
        _check_choice("animate behaviour", animate, ANIMATE)
        _check_choice("obs_mode", obs_mode, OBS_MODES)
        _check_choice("render_mode", render_mode, (None,) + tuple(self.metadata["render_modes"]))
        if not isinstance(stochastic, (bool, np.bool_)):
            raise ValueError(f"stochastic must be True or False, got {stochastic!r}")
        if max_steps is not None and (int(max_steps) != max_steps or max_steps < 1):
            raise ValueError(f"max_steps must be a positive integer or None, got {max_steps!r}")
        self.world, self.animate, self.stochastic = world, animate, bool(stochastic)
        self.obs_mode, self.render_mode, self.max_steps = obs_mode, render_mode, max_steps
        self.quadrant_behaviors = tuple(b.format(animate=animate) for b in WORLDS[world])
        self.areas = [Area(k) for k in range(4)]
        self.area_bounds = [(a.c[0] - INNER, a.c[0] + INNER, a.c[1] - INNER, a.c[1] + INNER) for a in self.areas]
        self.slot_quadrant = np.repeat(np.arange(4), SLOTS_PER_AREA)
        n_agents = [BEHAVIOR_CLASSES[b].n_agents for b in self.quadrant_behaviors]
        self.slot_present = np.array([j < n for n in n_agents for j in range(SLOTS_PER_AREA)])
        self.groups = [[2 * k + j for j in range(n)] for k, n in enumerate(n_agents)]
        self.group_animate = [BEHAVIOR_CLASSES[b].animate for b in self.quadrant_behaviors]
        self.slot_list = np.flatnonzero(self.slot_present).tolist()  # slots that hold a body, in order
        self.slot_quadrant_list = self.slot_quadrant.tolist()
        self.first_body = np.searchsorted(self.slot_quadrant[self.slot_list], np.arange(5)).tolist()  # per quadrant
        self.default_aux = np.array([[a.c[0] + dx, a.c[1] + dz] for a in self.areas for dx, dz in AUX_LOCAL])
        self.action_space = spaces.Discrete(len(GAZE_STEPS_DEG))
        if obs_mode == "oracle":
            self.observation_space = spaces.Box(-1.0, 1.0, (OBS_DIM,), np.float32)
        else:
            self.observation_space = spaces.Box(0, 255, (IMG, IMG, 3), np.uint8)
        self.renderer = None
        self.occluders = self._occluder_polygons()

    # -- layout --------------------------------------------------------------------------------
    def _occluder_polygons(self):
        """Peekaboo quadrants get an occluder box between the hiding spot and the eye."""
        polys = []
        for area, beh in zip(self.areas, self.quadrant_behaviors):
            if beh == "peekaboo":
                polys.append([area.local(0.2 + dr, dt) for dr, dt in
                              ((-OCC_HALF_D, -OCC_HALF_W), (OCC_HALF_D, -OCC_HALF_W),
                               (OCC_HALF_D, OCC_HALF_W), (-OCC_HALF_D, OCC_HALF_W))])
        return polys

    def _build_space(self):
        space = pymunk.Space()
        space.iterations = 10
        space.collision_slop = 0.005  # metres: the default 0.1 lets spheres of radius 0.35 overlap visibly
        static = space.static_body
        for area in self.areas:  # four walls around each play area
            cx, cz, h = area.c[0], area.c[1], AREA_HALF - 0.05 + WALL_R
            corners = [(cx - h, cz - h), (cx + h, cz - h), (cx + h, cz + h), (cx - h, cz + h)]
            for i in range(4):
                space.add(pymunk.Segment(static, corners[i], corners[(i + 1) % 4], WALL_R))
        for p in self.aux:
            space.add(pymunk.Circle(static, AUX_R, tuple(p)))
        for poly in self.occluders:
            space.add(pymunk.Poly(static, [tuple(v) for v in poly]))
        for slot in self.slot_list:  # bodies in slot order: the order pymunk.batch reads and writes
            body = pymunk.Body(1.0, pymunk.moment_for_circle(1.0, 0, AGENT_R))
            body.position = tuple(self.pos[slot])
            space.add(body, pymunk.Circle(body, AGENT_R))
        # pymunk.batch visits the dynamic bodies in insertion order, then the static body: one extra row
        self.velocity = array.array("d", [0.0] * 2 * (len(self.slot_list) + 1))  # (vx, vz) per body
        self.velocity_buf, self.position_buf = pymunk.batch.Buffer(), pymunk.batch.Buffer()
        self.velocity_buf.set_float_buf(self.velocity)
        return space

    # -- pickling (checkpoints that resume mid-episode): drop the C buffers and the render cache --
    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("velocity_buf", None), state.pop("position_buf", None)
        state["renderer"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        if "velocity" in state:
            self.velocity_buf, self.position_buf = pymunk.batch.Buffer(), pymunk.batch.Buffer()
            self.velocity_buf.set_float_buf(self.velocity)

    # -- gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """options: {"aux": (4 * N_AUX, 2) array} places the auxiliary objects (validation cases),
        {"gaze_deg": float} sets the initial gaze."""
        super().reset(seed=as_seed(seed))
        options = options or {}
        self.aux = np.array(options.get("aux", self.default_aux), dtype=np.float64).reshape(4 * N_AUX, 2)
        # Section 3: the stochastic variants are of the animate behaviours; static, periodic and noise are
        # the same in both worlds.
        self.behaviors = [BEHAVIOR_CLASSES[b](area, [tuple(p) for p in self.aux[N_AUX * k:N_AUX * (k + 1)]],
                                              self.stochastic and BEHAVIOR_CLASSES[b].animate, self.np_random)
                          for k, (area, b) in enumerate(zip(self.areas, self.quadrant_behaviors))]
        self.pos = [[0.0, 0.0] for _ in range(N_SLOTS)]  # true (x, z) per slot; absent slots stay 0
        for k, beh in enumerate(self.behaviors):
            for s, p in zip(self.groups[k], beh.reset()):
                self.pos[s] = [float(p[0]), float(p[1])]
        self.space = self._build_space()
        lattice = GAZE_LATTICE_DEG * self.np_random.integers(round(360 / GAZE_LATTICE_DEG))  # drawn either way
        self.gaze_deg = float(options.get("gaze_deg", lattice))
        self.gazed = self.gazed_quadrant()
        self.t = 0
        self.x_aux = (self.aux / ROOM_HALF).ravel().tolist()
        if self.renderer is not None:
            self.renderer.set_scene(self.aux, self.occluders)
        return self._observe(), self._info()

    @property
    def true_pos(self):
        """(N_SLOTS, 2) float array of the agents' true (x, z); zeros for absent slots."""
        return np.array(self.pos)

    def step(self, action):
        if not (type(action) in (int, np.int64) and 0 <= action < 9):  # fast path for plain ints
            self._check_action(action)
        self.gaze_deg = (self.gaze_deg + GAZE_STEPS_DEG[int(action)]) % 360.0
        self.gazed = self.gazed_quadrant()
        pos, vel = self.pos, self.velocity
        i = 0  # body index (bodies are in slot order)
        for k, beh in enumerate(self.behaviors):  # each program proposes where its agents go next
            slots = self.groups[k]
            x0, x1, z0, z1 = self.area_bounds[k]
            for s, (qx, qz) in zip(slots, beh.targets([pos[s] for s in slots], self.gazed == k)):
                qx, qz = min(max(qx, x0), x1), min(max(qz, z0), z1)  # inside the walls
                vel[2 * i], vel[2 * i + 1] = (qx - pos[s][0]) / DT, (qz - pos[s][1]) / DT
                i += 1
        pymunk.batch.set_space_bodies(self.space, pymunk.batch.BodyFields.VELOCITY, self.velocity_buf)
        self.space.step(DT)  # pymunk resolves contacts with walls, objects and the other agent
        self.position_buf.clear()
        pymunk.batch.get_space_bodies(self.space, pymunk.batch.BodyFields.POSITION, self.position_buf)
        flat = memoryview(self.position_buf.float_buf()).cast("d").tolist()
        for i, s in enumerate(self.slot_list):
            pos[s] = flat[2 * i:2 * i + 2]
        self.t += 1
        truncated = self.max_steps is not None and self.t >= self.max_steps
        return self._observe(), 0.0, False, truncated, self._info()

    def _check_action(self, action):
        if not (isinstance(action, (int, np.integer)) and 0 <= action < len(GAZE_STEPS_DEG)):
            raise ValueError(f"invalid action {action!r}; allowed: integers 0..{len(GAZE_STEPS_DEG) - 1}")

    # -- what the curious agent sees ---------------------------------------------------------------
    def gazed_quadrant(self, gaze_deg=None):
        """Quadrant whose area centre lies within the FOV of the gaze (now, or gaze_deg) (-1 if none)."""
        return gazed_quadrant(self.gaze_deg if gaze_deg is None else gaze_deg)

    def visible(self, gaze_deg=None):
        """(N_SLOTS,) list of 0.0/1.0: present, centre inside the FOV, not behind an occluder.
        Only the area whose bearing is nearest the gaze can be in view (areas span +-17 deg around
        bearings 90 deg apart, the FOV +-25 deg), so only its slots are tested."""
        g = self.gaze_deg if gaze_deg is None else gaze_deg
        m = [0.0] * N_SLOTS
        k = nearest_quadrant(g)
        for s in self.slot_list[self.first_body[k]:self.first_body[k + 1]]:
            x, z = self.pos[s]
            if abs(_angle_diff_deg(math.degrees(math.atan2(z, x)), g)) <= FOV_DEG / 2 and \
                    not any(_segment_hits_polygon(x, z, poly) for poly in self.occluders):
                m[s] = 1.0
        return m

    def _observe(self):
        m = self.mask_list = self.visible()
        if self.obs_mode == "rgb":
            return self._renderer().first_person(self.gaze_deg, self.true_pos, self.mask)
        g = math.radians(self.gaze_deg)
        c = [v * (m[s] / ROOM_HALF) for s, p in enumerate(self.pos) for v in p]  # masked positions
        return np.array(c + m + self.x_aux + [math.cos(g), math.sin(g)], np.float32)

    @property
    def mask(self):
        """(N_SLOTS,) bool: which slots are in view now (the paper's m_t)."""
        return np.array(self.mask_list, bool)

    def _info(self):
        q = self.slot_quadrant_list[self.mask_list.index(1.0)] if 1.0 in self.mask_list else -1
        return {"true_pos": self.true_pos, "visible": self.mask, "gaze_deg": self.gaze_deg,
                "visible_quadrant": q, "visible_behavior": self.quadrant_behaviors[q] if q >= 0 else "none",
                "gazed_quadrant": self.gazed}

    def _renderer(self):
        if self.renderer is None:
            self.renderer = Renderer(self.aux, self.occluders, self.quadrant_behaviors)
        return self.renderer

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        r = self._renderer()
        fp = r.first_person(self.gaze_deg, self.true_pos, self.mask)
        return np.concatenate([np.kron(fp, np.ones((2, 2, 1), np.uint8)),
                               r.top_down(self.gaze_deg, self.true_pos, self.slot_present)], axis=1)


OBS_DIM = N_SLOTS * 3 + 4 * N_AUX * 2 + 2


def _segment_hits_polygon(x, z, poly):
    """Does the segment from the eye (origin) to (x, z) cross an edge of the polygon (V, 2)?"""
    for i in range(len(poly)):
        (ax, az), (bx, bz) = poly[i], poly[(i + 1) % len(poly)]
        ex, ez = bx - ax, bz - az
        den = x * ez - z * ex  # cross(d, e) with d = (x, z)
        if den == 0.0:
            continue
        s = (ax * ez - az * ex) / den  # along the eye ray
        u = (ax * z - az * x) / den  # along the edge
        if 0.0 <= s <= 1.0 and 0.0 <= u <= 1.0:
            return True
    return False


# -- rendering: a pinhole camera over a column-cast static scene plus shaded spheres --------------


class Renderer:
    """First-person 64x64 views and a top-down map. The static scene (floor, room walls, play-area
    fences, auxiliary cylinders, occluders) is ray-cast per image column once per gaze angle and
    cached with its depth; each frame then copies it and draws the in-view spheres far to near,
    depth-tested against the cached depth so occluders hide what is behind them."""

    FOCAL = (IMG / 2) / math.tan(math.radians(FOV_DEG / 2))
    MAP = 128

    def __init__(self, aux, occluders, quadrant_behaviors):
        self.quadrant_behaviors = quadrant_behaviors
        self.set_scene(aux, occluders)
        px = (np.arange(IMG) - (IMG - 1) / 2) / self.FOCAL
        self.px = px  # (IMG,) horizontal/vertical tangent per pixel
        self.light = np.array([-0.4, 0.7, 0.6]) / np.linalg.norm([-0.4, 0.7, 0.6])

    def set_scene(self, aux, occluders):
        self.cache = {}
        h = 0.15  # fences: low walls around each area
        segs, cyls = [], [(p, AUX_R, AUX_H, (0.85, 0.55, 0.35)) for p in aux]
        for k in range(4):
            a = Area(k)
            cx, cz, s = a.c[0], a.c[1], AREA_HALF
            cs = [(cx - s, cz - s), (cx + s, cz - s), (cx + s, cz + s), (cx - s, cz + s)]
            segs += [(cs[i], cs[(i + 1) % 4], h, (0.75, 0.75, 0.7)) for i in range(4)]
        for poly in occluders:
            segs += [(tuple(poly[i]), tuple(poly[(i + 1) % 4]), OCC_H, (0.3, 0.3, 0.35)) for i in range(4)]
        R = ROOM_HALF
        room = [(-R, -R), (R, -R), (R, R), (-R, R)]
        segs += [(room[i], room[(i + 1) % 4], 2.5, (0.8, 0.82, 0.9)) for i in range(4)]
        self.segs, self.cyls, self.aux, self.occluders = segs, cyls, aux, occluders
        self.map_static = None

    def _static(self, gaze_deg):
        """(IMG, IMG, 3) float image and (IMG, IMG) depth of everything but the spheres."""
        key = round(gaze_deg * 1000)
        if key in self.cache:
            return self.cache[key]
        g = math.radians(gaze_deg)
        fwd, right = np.array([math.cos(g), math.sin(g)]), np.array([math.sin(g), -math.cos(g)])
        d = fwd[None] + self.px[:, None] * right[None]  # (IMG, 2) column ray directions, forward comp. 1
        rows = self.px[:, None]  # (IMG, 1) vertical tangent, + is down
        img = np.empty((IMG, IMG, 3))
        # floor (checkerboard) below the horizon, ceiling above
        below = rows > 0  # (IMG, 1)
        t_floor = CAM_H / np.where(below, rows, 1.0)  # (IMG, 1) depth where the floor shows
        fx, fz = t_floor * d[None, :, 0], t_floor * d[None, :, 1]  # (IMG, IMG) floor point
        checker = ((np.floor(fx / 2) + np.floor(fz / 2)) % 2)[..., None]
        fade = np.exp(-t_floor / 25.0)[..., None]
        floor = (0.45 + 0.08 * checker) * (0.6 + 0.4 * fade) * np.array([1.0, 0.95, 0.85])
        img[:] = np.where(below[..., None], floor, np.array([0.55, 0.6, 0.7]))
        depth = np.full((IMG, IMG), np.inf)

        def paint(t, height, color):  # t: (IMG,) depth per column (inf: no hit)
            top = (IMG - 1) / 2 - self.FOCAL * (height - CAM_H) / t
            bot = (IMG - 1) / 2 + self.FOCAL * CAM_H / t
            r = np.arange(IMG)[:, None]
            cover = (r >= np.floor(top)[None]) & (r <= np.ceil(bot)[None]) & (t[None] < depth)
            shade = np.clip(1.3 - t / 20.0, 0.5, 1.0)  # (IMG,) darker with distance
            img[cover] = (np.asarray(color)[None, None] * shade[None, :, None] * np.ones((IMG, 1, 1)))[cover]
            depth[cover] = np.broadcast_to(t[None], (IMG, IMG))[cover]

        for a, b, height, color in self.segs:
            a, b = np.asarray(a), np.asarray(b)
            e = b - a
            den = d[:, 0] * e[1] - d[:, 1] * e[0]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (a[0] * e[1] - a[1] * e[0]) / den
                u = (a[0] * d[:, 1] - a[1] * d[:, 0]) / den
            paint(np.where((t > 1e-6) & (u >= 0) & (u <= 1), t, np.inf), height, color)
        for c, rad, height, color in self.cyls:
            c = np.asarray(c)
            aa = (d * d).sum(1)
            bb = -2 * (d @ c)
            cc = c @ c - rad * rad
            disc = bb * bb - 4 * aa * cc
            with np.errstate(invalid="ignore"):
                t = (-bb - np.sqrt(disc)) / (2 * aa)
            paint(np.where((disc >= 0) & (t > 0), t, np.inf), height, color)
        self.cache[key] = (img, depth)
        return img, depth

    def first_person(self, gaze_deg, pos, mask):
        """(IMG, IMG, 3) uint8: the static scene plus the in-view agents as shaded spheres."""
        img, depth = self._static(gaze_deg)
        img = img.copy()
        g = math.radians(gaze_deg)
        fwd, right = (math.cos(g), math.sin(g)), (math.sin(g), -math.cos(g))
        slots = np.flatnonzero(mask)
        t = pos[slots] @ np.array(fwd)  # (n,) depth of each sphere centre
        for i in np.argsort(-t):  # far to near
            s, ts = slots[i], t[i]
            lat = pos[s] @ np.array(right)
            uc = (IMG - 1) / 2 + self.FOCAL * lat / ts
            vc = (IMG - 1) / 2 + self.FOCAL * (CAM_H - AGENT_R) / ts
            rho = self.FOCAL * AGENT_R / ts
            u0, u1 = max(int(uc - rho) - 1, 0), min(int(uc + rho) + 2, IMG)
            v0, v1 = max(int(vc - rho) - 1, 0), min(int(vc + rho) + 2, IMG)
            if u0 >= u1 or v0 >= v1:
                continue
            du = (np.arange(u0, u1)[None] - uc) / rho  # (1, w)
            dv = (np.arange(v0, v1)[:, None] - vc) / rho  # (h, 1)
            rr = du * du + dv * dv
            inside = (rr <= 1.0) & (ts < depth[v0:v1, u0:u1])
            nz = np.sqrt(np.clip(1.0 - rr, 0, 1))
            lam = np.clip(-du * self.light[0] - dv * self.light[1] + nz * self.light[2], 0, 1)
            shade = (0.25 + 0.75 * lam)[..., None] * AGENT_COLORS[s]
            patch = img[v0:v1, u0:u1]
            patch[inside] = shade[inside]
        return (img * 255).astype(np.uint8)

    def top_down(self, gaze_deg, pos, present):
        """(MAP, MAP, 3) uint8 map: areas, objects, agents and the gaze cone (x right, z up)."""
        n = self.MAP
        scale = n / (2 * ROOM_HALF)
        xs = (np.arange(n) + 0.5) / scale - ROOM_HALF
        X, Z = np.meshgrid(xs, xs[::-1])  # (n, n) world coords of each pixel
        if self.map_static is None:
            m = np.full((n, n, 3), 0.95)
            for k in range(4):
                a = Area(k)
                inside = (np.abs(X - a.c[0]) <= AREA_HALF) & (np.abs(Z - a.c[1]) <= AREA_HALF)
                m[inside] = (0.85, 0.85, 0.8) if self.quadrant_behaviors[k] != "noise" else (0.85, 0.8, 0.8)
            for p in self.aux:
                m[(X - p[0]) ** 2 + (Z - p[1]) ** 2 <= (AUX_R + 0.1) ** 2] = (0.85, 0.55, 0.35)
            for poly in self.occluders:
                c = np.mean(poly, axis=0)
                m[(X - c[0]) ** 2 + (Z - c[1]) ** 2 <= OCC_HALF_W ** 2] = (0.3, 0.3, 0.35)
            self.map_static = m
        m = self.map_static.copy()
        ang = np.degrees(np.arctan2(Z, X))
        cone = np.abs(_angle_diff_deg(ang, gaze_deg)) <= FOV_DEG / 2
        m[cone] *= np.array([1.0, 1.0, 0.75])
        for s in np.flatnonzero(present):
            m[(X - pos[s, 0]) ** 2 + (Z - pos[s, 1]) ** 2 <= (AGENT_R + 0.1) ** 2] = AGENT_COLORS[s]
        m[X ** 2 + Z ** 2 <= 0.5 ** 2] = 0.1
        return (m * 255).astype(np.uint8)


if "Playroom-v0" not in gym.registry:  # `python envs.py` imports this file twice (as __main__ and envs)
    gym.register(id="Playroom-v0", entry_point="envs:PlayroomEnv")


# -- validation cases (Section 6, mu) -------------------------------------------------------------


def validation_set(behavior, stochastic=False, n=8, seed=0, T=40):
    """Held-out trajectories per behaviour for the validation loss L_mu (Section 6).

    The gaze is fixed on the behaviour's quadrant (quadrant 3 for animate behaviours, its mixture
    quadrant otherwise), at the lattice angle nearest the quadrant's bearing (48, 132, 228 or 312 deg:
    one the agent's gaze takes; the whole play area stays in view), and each trajectory has the crafted
    variation of Section 6 (the paper's Appendix F is missing; these are our choices): reaching with its
    three objects at new random places; peekaboo watched from the start with its game already under way,
    at a phase of its GAME_CYCLE that differs between trajectories (distinct warm-up steps under the gaze,
    up to GAME_CYCLE trajectories), left at a random step and watched again a few steps later (the gaze's
    effect is what there is to predict in a contingent behaviour); static at a new random place; every
    other behaviour from a new phase (a random number of warm-up steps).
    Returns obs (n, T + 1, OBS_DIM) float32, actions (n, T) int64 (action t leads from obs t to t+1),
    and `quadrant`, the index of the component group I_k that the case scores.
    """
    _check_choice("behaviour", behavior, BEHAVIORS)
    animate = behavior if behavior in ANIMATE else "chasing"
    env = PlayroomEnv("mixture", animate, stochastic)
    q = 3 if behavior in ANIMATE else ("static", "periodic", "noise").index(behavior)
    rng = np.random.default_rng(seed)
    obs, acts = np.zeros((n, T + 1, OBS_DIM), np.float32), np.zeros((n, T), np.int64)
    if behavior == "peekaboo":  # distinct phases of the game (its deterministic states repeat after GAME_CYCLE)
        phases = np.resize(rng.permutation(Peekaboo.GAME_CYCLE), n)
    for i in range(n):
        aux = env.default_aux.copy()
        if behavior == "reaching":  # new object places, well apart, inside the area
            while True:
                local = rng.uniform(-1.25, 1.25, (N_AUX, 2))
                if min(np.hypot(*(local[a] - local[b])) for a in range(3) for b in range(a)) > 1.2:
                    break
            aux[N_AUX * q:N_AUX * (q + 1)] = np.array(env.areas[q].c) + local
        gaze = lattice_gaze(env.areas[q].bearing_deg)
        ob, _ = env.reset(seed=int(rng.integers(2 ** 31)), options={"aux": aux, "gaze_deg": gaze})
        # new start state: warm the program up (peekaboo: its game, watched) for a random number of steps
        for _ in range(int(phases[i]) if behavior == "peekaboo" else int(rng.integers(0, 40))):
            ob, *_ = env.step(0)
        schedule = np.zeros(T, np.int64)
        if behavior == "peekaboo":  # look away at step t1, back at t2
            t1 = int(rng.integers(6, T // 2))
            t2 = t1 + int(rng.integers(3, 9))
            schedule[[t1, t2]] = [7, 8]  # +96, -96
        obs[i, 0] = ob
        for t, a in enumerate(schedule):
            ob, *_ = env.step(int(a))
            obs[i, t + 1], acts[i, t] = ob, a
    return {"obs": obs, "actions": acts, "quadrant": q}


# -- python envs.py playroom ----------------------------------------------------------------------


def save_gif(frames, path, fps=10):
    """Write (H, W, 3) uint8 frames as a looping GIF (pillow, which matplotlib already needs)."""
    from PIL import Image
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


def save_png(frame, path):
    from PIL import Image
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    Image.fromarray(frame).save(path)


def save_annotated_png(frame, path, panels, key=(), labels=()):
    """A rendered frame as a figure that explains itself: panels [(first column, last column, title)] of the
    frame side by side, labels [(panel index, x, y pixel in that panel, text)] on them, and a colour key
    [(name, (r, g, b) 0..255)] below. Returns the texts drawn (titles, labels, key names)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch
    widths = [b - a for a, b, _ in panels]
    inch, ncol = 3.2 / frame.shape[0], min(len(key), 5)  # the frame drawn 3.2 inches high
    key_h = 0.15 + 0.17 * -(-len(key) // ncol) if key else 0.05  # inches under the panels
    width, height = 0.1 * (len(panels) + 1) + inch * sum(widths), 3.2 + 0.45 + key_h
    fig, axes = plt.subplots(1, len(panels), figsize=(width, height), squeeze=False,
                             gridspec_kw=dict(width_ratios=widths, left=0.1 / width, right=1 - 0.1 / width,
                                              bottom=key_h / height, top=1 - 0.45 / height, wspace=0.05))
    for i, (ax, (a, b, title)) in enumerate(zip(axes[0], panels)):
        ax.imshow(frame[:, a:b], interpolation="nearest")
        ax.set(xticks=[], yticks=[])
        ax.set_title(title, fontsize=8)
        for j, x, y, text in labels:
            if j == i:
                ax.text(x, y, text, fontsize=6, ha="center", va="center",
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
    if key:
        fig.legend(handles=[Patch(color=np.asarray(c) / 255, label=n) for n, c in key], loc="lower center",
                   ncol=ncol, fontsize=6, frameon=False, borderaxespad=0.1)
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [t for _, _, t in panels] + [t for *_, t in labels] + [n for n, _ in key]


def save_playroom_figure(env, frame, path):
    """The Playroom frame (PlayroomEnv.render) with its two views titled, each quadrant's behaviour named on the
    map and a key."""
    fp, n = 2 * IMG, Renderer.MAP
    scale = n / (2 * ROOM_HALF)
    labels = [(1, (Area(k).c[0] + ROOM_HALF) * scale, (ROOM_HALF - Area(k).c[1] - AREA_HALF - 1.2) * scale, f"{k}: {b}")
              for k, b in enumerate(env.quadrant_behaviors)]
    key = [("field of view", (242, 242, 180)), ("curious agent", (25, 25, 25)), ("object", (217, 140, 89)),
           ("occluder", (77, 77, 89))]
    return save_annotated_png(frame, path, [(0, fp, "first-person view (rendered)"),
                                     (fp, fp + n, "top-down map (quadrant: behaviour)")], key, labels)


def playroom_main(argv=None):
    p = argparse.ArgumentParser(prog="python envs.py playroom",
                                description="Random gaze in the Playroom: steps/s per observation mode and a GIF.")
    p.add_argument("--world", default="mixture", choices=tuple(WORLDS), help="which world (quadrant layout)")
    p.add_argument("--animate", default="chasing", choices=ANIMATE, help="the animate behaviour in quadrant 3")
    p.add_argument("--stochastic", action="store_true", help="use the stochastic variants of the behaviours")
    p.add_argument("--steps", type=int, default=20000, help="random steps timed per observation mode")
    p.add_argument("--gif-steps", type=int, default=120, help="frames in the GIF (0: no GIF)")
    p.add_argument("--seed", type=int, default=0, help="seed for the env and the random actions")
    p.add_argument("--out", default="runs/envs/playroom", help="output folder for the GIF")
    p.add_argument("--frame", default="", help="also save the GIF frame with the most agents in view, titled and labelled, as this PNG")
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error("--steps must be >= 1")
    for mode in OBS_MODES:
        env = PlayroomEnv(args.world, args.animate, args.stochastic, obs_mode=mode)
        env.reset(seed=args.seed)
        actions = np.random.default_rng(args.seed).integers(0, 9, args.steps).tolist()
        t0, c0 = time.perf_counter(), time.process_time()  # CPU time: robust to other processes
        for a in actions:
            env.step(a)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"playroom {args.world}/{args.animate} obs_mode={mode:6s}: {args.steps / cpu:9.0f} steps per CPU-second"
              f" (one core; {args.steps / wall:.0f} steps/s wall-clock)")
    if args.gif_steps > 0:
        env = PlayroomEnv(args.world, args.animate, args.stochastic, render_mode="rgb_array")
        env.reset(seed=args.seed)
        rng = np.random.default_rng(args.seed)
        frames, n_seen = [env.render()], [0]
        for _ in range(args.gif_steps):
            n_seen.append(env.step(int(rng.integers(9)))[4]["visible"].sum())
            frames.append(env.render())
        path = os.path.join(args.out, f"random_{args.world}_{args.animate}.gif")
        save_gif(frames, path)
        print(f"wrote {path}")
        if args.frame:
            save_playroom_figure(env, frames[int(np.argmax(n_seen))], args.frame)
            print(f"wrote {args.frame}")


# =====================================================================================
# == VoxelMine (RWM paper, Sections 3.1.1 and 4) =====================================
# =====================================================================================
# A small Minecraft-like voxel world for the diamond ladder (stone -> iron -> gold -> diamond).
# Read with the RWM paper: Section 3.1.1 (voxel observations, the
# air / liquid / diggable / unbreakable masks that the graph constructor of rwm.py builds on) and
# Section 4 (tasks, "blocks break fast", "born with the tools", Table 1's SR / SL / SVR).


VOXELMINE_ID = "VoxelMine-v0"

# -- seed discipline: which worlds train, which tune, which score -------------------------------
# World w is the world of reset(seed=w). Three disjoint ranges, used by every script:
TRAIN_WORLDS = range(0, 900_000)            # training episodes (reset(seed=None) draws from here)
TUNE_WORLDS = range(900_000, 1_000_000)     # choosing defaults (e.g. rwm.py's frontier rule)
EVAL_WORLDS_START = 1_000_000               # every reported number: worlds 1,000,000, 1,000,001, ...


def train_world(seed, episode):
    """World of training episode `episode` of training seed `seed`: always in TRAIN_WORLDS."""
    return (int(seed) * 100_003 + int(episode)) % len(TRAIN_WORLDS)


def as_seed(seed):
    """reset()'s seed as a Python int (None stays None): any integer type names the world it says;
    a bool, float or string is refused with a ValueError (gymnasium would take True as world 1)."""
    if seed is None or (isinstance(seed, numbers.Integral) and not isinstance(seed, bool)):
        return None if seed is None else int(seed)
    raise ValueError(f"seed must be None or an integer (int or numpy integer), got {seed!r} "
                     f"of type {type(seed).__name__}")


def check_eval_worlds(first, name="eval seed"):
    """Raise ValueError unless worlds first, first + 1, ... can never be training worlds."""
    if int(first) < TUNE_WORLDS.start:
        raise ValueError(f"{name} must be >= {TUNE_WORLDS.start:,} (worlds below are training worlds; "
                         f"{TUNE_WORLDS.start:,}.. tune, {EVAL_WORLDS_START:,}.. evaluate), got {first}")

# -- blocks and semantic classes ------------------------------------------------------------
AIR, WATER, LAVA, DIRT, GRASS, STONE, IRON, GOLD, DIAMOND, BEDROCK = range(10)
UNKNOWN = 10  # observation only: a block the agent cannot see (not exposed to a visible open cell)
NUM_BLOCK_IDS = 11  # ids 0..10 appear in observations
BLOCK_NAMES = ("air", "water", "lava", "dirt", "grass", "stone", "iron", "gold", "diamond",
               "bedrock", "unknown")

# Semantic classes of Section 3.1.1: b^air, b^liq, b^dig, b^unb (b^solid = dig | unb).
SEM_AIR, SEM_LIQUID, SEM_DIGGABLE, SEM_UNBREAKABLE, SEM_UNKNOWN = range(5)
SEM_NAMES = ("air", "liquid", "diggable", "unbreakable", "unknown")
# SEMANTIC[block_id] -> semantic class; index it with a whole voxel array: SEMANTIC[voxels].
SEMANTIC = np.array([SEM_AIR, SEM_LIQUID, SEM_LIQUID, SEM_DIGGABLE, SEM_DIGGABLE, SEM_DIGGABLE,
                     SEM_DIGGABLE, SEM_DIGGABLE, SEM_DIGGABLE, SEM_UNBREAKABLE, SEM_UNKNOWN],
                    dtype=np.int8)
IS_SOLID = np.isin(SEMANTIC, (SEM_DIGGABLE, SEM_UNBREAKABLE))  # (11,) bool: cannot be entered
IS_TRANSPARENT = np.zeros(NUM_BLOCK_IDS, bool)                # (11,) bool: light/sight passes
IS_TRANSPARENT[[AIR, WATER]] = True
# Consecutive dig actions needed to break a block (RWM Section 4: blocks break fast, not at once:
# dirt 1, stone 2, ore 3); 0 = cannot be dug (air, liquids, bedrock).
HARDNESS = np.array([0, 0, 0, 1, 1, 2, 3, 3, 3, 0, 0], dtype=np.int8)


def semantic_class(block_ids):
    """Map block ids (any int array, UNKNOWN allowed) to semantic classes SEM_* (same shape)."""
    return SEMANTIC[np.asarray(block_ids)]


VOXELMINE_TASKS = ("stone", "iron", "gold", "diamond")
LADDER = (STONE, IRON, GOLD, DIAMOND)                  # +1 reward the first time each is collected
INVENTORY_ITEMS = (DIRT, STONE, IRON, GOLD, DIAMOND)   # obs["inventory"][i] counts this block
_ITEM_SLOT = {DIRT: 0, GRASS: 0, STONE: 1, IRON: 2, GOLD: 3, DIAMOND: 4}  # grass drops dirt
VOXELMINE_ACTIONS = ("noop", "forward", "turn_left", "turn_right", "dig_forward", "dig_forward_head",
                     "dig_down", "dig_up", "place_forward", "up")
(A_NOOP, A_FORWARD, A_LEFT, A_RIGHT, A_DIG_F, A_DIG_FH, A_DIG_DOWN, A_DIG_UP, A_PLACE,
 A_UP) = range(10)
# facing index -> (dx, dz); turn_right is +1 (right-handed, Y up: from +z, right is -x).
FACING_DIRS = ((0, 1), (-1, 0), (0, -1), (1, 0))
FACING_NAMES = ("+z", "-x", "-z", "+x")



def dig_cell(action, feet, facing):
    """The cell (x, y, z) a dig action hits for an agent with its feet at `feet` facing 0..3: in front at feet
    or head level, under the feet, above the head; None for any other action."""
    x, y, z = feet
    if action == A_DIG_F or action == A_DIG_FH:
        dx, dz = FACING_DIRS[facing]
        return (x + dx, y + (action == A_DIG_FH), z + dz)
    if action == A_DIG_DOWN:
        return (x, y - 1, z)
    return (x, y + 2, z) if action == A_DIG_UP else None


MAX_HEALTH = 10
MAX_BREATH = 15        # steps with the head under water before drowning starts (1 health/step)
REGEN_EVERY = 50       # +1 health every this many steps (not while drowning)
SAFE_FALL = 3          # falls of more than this many blocks cost (fall - 3) health
LAVA_HOPS = 2          # after flowing into a dug cell at once, lava spreads this many more hops ...
LAVA_HOP_DELAY = 3     # ... one hop every this many steps (paper silent: slow, so that fleeing works)
INV_MAX = 9999

PALETTE = np.array([  # RGB per block id (air = sky)
    (135, 185, 235), (50, 90, 200), (235, 95, 20), (125, 85, 50), (85, 160, 60), (125, 125, 125),
    (205, 160, 125), (245, 210, 40), (70, 235, 225), (35, 35, 35), (0, 0, 0)], dtype=np.float32)


if VOXELMINE_ID not in gym.registry:
    gym.register(id=VOXELMINE_ID, entry_point="envs:VoxelMineEnv")


# -- world generation ----------------------------------------------------------------------
def _interp_matrix(n, cells):
    """(n, cells) linear-interpolation weights: a coarse axis of `cells` knots spread over n."""
    pos = np.linspace(0, cells - 1, n)
    i0 = np.minimum(pos.astype(int), cells - 2)
    w = pos - i0
    m = np.zeros((n, cells), np.float32)
    m[np.arange(n), i0] = 1 - w
    m[np.arange(n), i0 + 1] = w
    return m


def _smooth_noise(rng, shape, cell):
    """Value noise in [-1, 1]-ish: random knots every `cell` voxels, (bi/tri)linear in between."""
    coarse = [max(2, n // cell + 2) for n in shape]
    g = rng.uniform(-1, 1, coarse).astype(np.float32)
    for ax, n in enumerate(shape):
        g = np.moveaxis(np.tensordot(_interp_matrix(n, coarse[ax]), np.moveaxis(g, ax, 0), 1), 0, ax)
    return g


def generate_world(rng, size=(32, 32, 32), diamond_veins_per_1024=4.0):
    """Generate a world: (W, H, D) uint8 block ids indexed [x, y, z], Y up; plus spawn (x, y, z).

    Layers (H = 32): bedrock at y = 0; stone; 2-4 dirt; grass on top at y ~ 0.56 H +- 5 (smooth
    2-D noise); lakes (water) where the surface lies below sea level; worm caves where two 3-D
    noise fields are both near zero (below the dirt); lava fills cave cells at y <= 3 plus a few
    hidden 1-3 cell pockets at y 2-7. Ore veins (random-walk blobs that replace stone only):
    iron y 5-18 (12 veins / 1024 columns, 2-6 cells), gold y 2-10 (6 / 1024, 2-5 cells), diamond
    y 1-6 (`diamond_veins_per_1024`, 1-4 cells each). Bounds: 1 <= #diamond <= 4 * n_diamond_veins
    with n_diamond_veins = max(1, round(diamond_veins_per_1024 * W * D / 1024)).
    """
    W, H, D = size
    cols = W * D / 1024.0
    world = np.full((W, H, D), STONE, np.uint8)
    ys = np.arange(H)[None, :, None]
    base = int(round(0.56 * H))
    hn = 0.7 * _smooth_noise(rng, (W, D), 10) + 0.3 * _smooth_noise(rng, (W, D), 4)
    height = np.clip(np.round(base + 5.0 * hn), 6, H - 6).astype(int)          # grass y
    dirt = 2 + np.round(1.0 + _smooth_noise(rng, (W, D), 6)).astype(int)       # 2..4
    h3 = height[:, None, :]
    world[ys > h3] = AIR
    world[(ys == h3)] = GRASS
    world[(ys < h3) & (ys >= h3 - dirt[:, None, :])] = DIRT
    sea = base - 2
    lake = (ys > h3) & (ys <= sea)
    world[lake] = WATER
    world[(ys == h3) & (h3 < sea)] = DIRT  # lake floors are dirt
    # worm caves: intersection of two noise "sheets" -> tubes
    n1 = _smooth_noise(rng, size, 8)
    n2 = _smooth_noise(rng, size, 8)
    cave = (np.abs(n1) < 0.09) & (np.abs(n2) < 0.16) & (ys >= 1) & (ys <= h3 - dirt[:, None, :] - 1)
    world[cave] = AIR
    world[cave & (ys <= 3)] = LAVA
    world[:, 0, :] = BEDROCK

    def put_veins(block, n, ylo, yhi, kmin, kmax, force=False):
        steps = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)])
        placed = 0
        for _ in range(n):
            for _try in range(20):
                s = np.array([rng.integers(0, W), rng.integers(ylo, yhi + 1), rng.integers(0, D)])
                if world[s[0], s[1], s[2]] == STONE:
                    break
            k = int(rng.integers(kmin, kmax + 1))
            pts = s + np.concatenate([[[0, 0, 0]], np.cumsum(steps[rng.integers(0, 6, k - 1)], 0)])
            for x, y, z in pts:
                if 0 <= x < W and ylo <= y <= yhi and 0 <= z < D and world[x, y, z] == STONE:
                    world[x, y, z] = block
                    placed += 1
        if force and placed == 0:  # guarantee one: put it in any stone cell of the range
            xs, yy, zs = np.nonzero(world[:, ylo:yhi + 1, :] == STONE)
            i = int(rng.integers(0, len(xs)))
            world[xs[i], yy[i] + ylo, zs[i]] = block

    put_veins(IRON, max(1, round(12 * cols)), 5, min(18, H - 8), 2, 6)
    put_veins(GOLD, max(1, round(6 * cols)), 2, 10, 2, 5)
    put_veins(DIAMOND, max(1, round(diamond_veins_per_1024 * cols)), 1, 6, 1, 4, force=True)
    for _ in range(max(1, round(4 * cols))):  # hidden lava pockets
        x, y, z = int(rng.integers(1, W - 1)), int(rng.integers(2, 8)), int(rng.integers(1, D - 1))
        for _k in range(int(rng.integers(1, 4))):
            if 0 <= x < W and 0 <= z < D and world[x, y, z] == STONE:
                world[x, y, z] = LAVA
            x += int(rng.integers(-1, 2)) if rng.random() < 0.5 else 0
            z += int(rng.integers(-1, 2))
    # spawn on dry land away from the border
    for _try in range(200):
        x, z = int(rng.integers(2, W - 2)), int(rng.integers(2, D - 2))
        y = int(height[x, z]) + 1
        if world[x, y - 1, z] == GRASS and world[x, y, z] == AIR and world[x, y + 1, z] == AIR:
            break
    return world, (x, y, z)


# -- first-person ray-cast tables ---------------------------------------------------------------
_RAY_CACHE = {}


def _ray_tables(res=64, hfov_deg=80.0, pitch_deg=-20.0, view=10.0):
    """Per facing, the voxels each of res*res rays passes through, precomputed once by DDA.

    The agent stands on integer cells and faces one of 4 directions, so each ray's voxel sequence
    relative to the feet cell is fixed: rendering is one gather + argmax, no per-frame DDA.
    Returns per facing: off (P, L, 3) int voxel offsets, face (P, L) int8 (entered face: 0/1 x,
    2 top, 3 bottom, 4/5 z), dist (P, L) float32 entry distance (inf = beyond view), tex (P, L)
    float32 shade (block-edge lines), up (P,) bool (ray points up: sky if nothing is hit)."""
    key = (res, hfov_deg, pitch_deg, view)
    if key in _RAY_CACHE:
        return _RAY_CACHE[key]
    out = []
    L = int(3 * view) + 3
    eye = np.array([0.5, 1.62, 0.5])
    t = np.tan(np.radians(hfov_deg) / 2)
    u = (np.arange(res) + 0.5) / res * 2 - 1
    uu, vv = np.meshgrid(u, -u)  # (res, res): column -> right, row -> down
    p = np.radians(pitch_deg)
    for fx, fz in FACING_DIRS:
        F = np.array([fx * np.cos(p), np.sin(p), fz * np.cos(p)])
        R = np.array([-fz, 0.0, fx])
        U = np.cross(R, F)
        d = F[None] + t * uu.reshape(-1, 1) * R[None] + t * vv.reshape(-1, 1) * U[None]
        d /= np.linalg.norm(d, axis=1, keepdims=True)                  # (P, 3)
        P = d.shape[0]
        cell = np.floor(np.broadcast_to(eye, (P, 3))).astype(int)
        step = np.where(d > 0, 1, -1)
        with np.errstate(divide="ignore"):
            tdelta = np.abs(1.0 / d)
            tmax = np.where(d > 0, (cell + 1 - eye) / d, (cell - eye) / d)
        tmax[~np.isfinite(tmax)] = np.inf
        offs = np.zeros((P, L, 3), int)
        face = np.zeros((P, L), np.int8)
        dist = np.zeros((P, L), np.float32)
        tex = np.ones((P, L), np.float32)
        offs[:, 0] = cell
        face[:, 0] = 2
        rows = np.arange(P)
        for k in range(1, L):
            ax = np.argmin(tmax, axis=1)
            tk = tmax[rows, ax]
            cell[rows, ax] += step[rows, ax]
            tmax[rows, ax] += tdelta[rows, ax]
            offs[:, k] = cell
            face[:, k] = np.where(ax == 0, (step[:, 0] < 0).astype(int),
                                  np.where(ax == 1, 2 + (step[:, 1] > 0), 4 + (step[:, 2] < 0)))
            dist[:, k] = np.where(tk < view, tk, np.inf)
            hit = eye + tk[:, None] * d                                 # entry point
            fr = hit - np.floor(hit)
            other = np.stack([np.where(ax == 0, fr[:, 1], fr[:, 0]),
                              np.where(ax == 2, fr[:, 1], fr[:, 2])], 1)
            edge = np.min(np.minimum(other, 1 - other), axis=1)
            tex[:, k] = np.where(edge < 0.05, 0.72, 1.0) * (0.93 + 0.07 * np.sign(
                np.sin(13.0 * other[:, 0]) * np.sin(11.0 * other[:, 1])))
        keep = int(np.isfinite(dist).any(0).nonzero()[0].max()) + 1    # drop steps past the view
        out.append(dict(off=offs[:, :keep], face=face[:, :keep], dist=dist[:, :keep],
                        tex=tex[:, :keep], up=d[:, 1] > 0.0))
    _RAY_CACHE[key] = out
    return out


FACE_SHADE = np.array([0.78, 0.78, 1.0, 0.5, 0.64, 0.64], np.float32)


def _is_int(v):
    """True for Python/numpy integers (and 0-d integer arrays), False for bools, floats and the rest."""
    v = v.item() if isinstance(v, np.ndarray) and v.ndim == 0 and v.dtype.kind in "iu" else v
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


class VoxelMineEnv(gym.Env):
    """Minecraft-like voxel mining (RWM paper, Sections 3.1.1 and 4), Y up, seeded numpy world.

    Args:
        task: "stone" | "iron" | "gold" | "diamond" (default) - the episode succeeds and ends when
            this material is collected.
        obs_mode: "voxels" (default) | "rgb" | "both".
        size: int or (W, H, D) world size in blocks (default 32 -> 32x32x32; each >= 16).
        max_steps: time budget (default 3000); reaching it truncates the episode.
        radius: half-side of the observed cube (default 4 -> 9x9x9).
        render_mode: None | "rgb_array" (first-person view beside a map of the known blocks).
        diamond_veins_per_1024: diamond vein density (default 4 per 1,024 columns, y 1-6).
        end_on_success: True (default): success ends the episode. False: only death or max_steps
            end it (evaluate_ladder: every episode is played to the time budget, Table 1's SVR).

    Actions (Discrete(10)):
        0 noop
        1 forward          move one cell in the facing direction; steps up automatically onto a
                           one-block ledge (needs head room); a two-block wall blocks
        2 turn_left        facing -= 1 (mod 4)
        3 turn_right       facing += 1 (mod 4); facings 0..3 = +z, -x, -z, +x
        4 dig_forward      hit the block in front at feet level
        5 dig_forward_head hit the block in front at head level
        6 dig_down         hit the block under the feet (the agent then falls into the hole)
        7 dig_up           hit the block above the head
        8 place_forward    put a dirt (else stone) block in front at feet level (into air, water
                           or lava - it plugs lava)
        9 up               swim up one cell in water; on land "pillar": rise one cell and place a
                           dirt/stone block under the feet (needs a free cell above the head)
    A block breaks after HARDNESS consecutive dig actions on it (dirt/grass 1, stone 2, ores 3;
    bedrock never) and goes into the inventory (grass drops dirt). Any other action resets the
    count. The agent is two cells tall (feet, head).

    Physics: gravity (falls are instant; more than 3 blocks cost fall - 3 health; water breaks a
    fall); in water the agent sinks one cell per step unless it takes "up"; with the head under
    water for more than 15 steps it loses 1 health per step; +1 health every 50 steps otherwise.
    Entering lava kills. Lava flows into a cell that digging opens next to it (from the side or
    above) at once, then spreads LAVA_HOPS = 2 more hops (sideways and down, into air) one hop
    every 3 steps, then stops. Water does not flow.

    Observation (Dict):
        voxels (2R+1, 2R+1, 2R+1) uint8: block ids of the world-aligned cube [dx, dy, dz] around
            the feet cell (agent feet at [R, R, R], head at [R, R+1, R]); a block is shown only
            if it is an open (air/water) cell connected to the agent through open cells inside
            the cube, or a block touching such a cell (6-neighbourhood); else UNKNOWN (10). Cells
            outside the world read BEDROCK (the unbreakable border) at the sides and bottom and
            AIR above.  (absent when obs_mode="rgb")
        rgb (64, 64, 3) uint8: first-person ray-cast view (obs_mode "rgb"/"both").
        position (3,) int32: feet cell (x, y, z).   facing: Discrete(4).
        inventory (5,) int32: counts of dirt, stone, iron, gold, diamond.
        health (1,) int32: 0..10.
    Reward: +1 the first time each of stone, iron, gold, diamond is collected; -1 on death.
    info: success, died, death_cause (None | "lava" | "fall" | "drowning"), collected_at (dict
    material -> step of first collection), steps.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    OBS_MODES = ("voxels", "rgb", "both")

    def __init__(self, task="diamond", obs_mode="voxels", size=32, max_steps=3000, radius=4,
                 render_mode=None, diamond_veins_per_1024=4.0, end_on_success=True):
        if task not in VOXELMINE_TASKS:
            raise ValueError(f"unknown task {task!r}; allowed: {', '.join(VOXELMINE_TASKS)}")
        if obs_mode not in self.OBS_MODES:
            raise ValueError(f"unknown obs_mode {obs_mode!r}; allowed: {', '.join(self.OBS_MODES)}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, 'rgb_array'")
        size = (size,) * 3 if _is_int(size) else tuple(size) if isinstance(size, (tuple, list)) else None
        if size is None or len(size) != 3 or not all(_is_int(s) and s >= 16 for s in size):
            raise ValueError(f"size must be an int or (W, H, D) of ints, every side >= 16, got {size!r}")
        size = tuple(int(s) for s in size)
        if not (_is_int(max_steps) and max_steps >= 1):
            raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
        if not (_is_int(radius) and 1 <= radius <= 8):
            raise ValueError(f"radius must be an int in 1..8, got {radius!r}")
        if not isinstance(end_on_success, (bool, np.bool_)):
            raise ValueError(f"end_on_success must be True or False, got {end_on_success!r}")
        if not (isinstance(diamond_veins_per_1024, (int, float, np.integer, np.floating))
                and not isinstance(diamond_veins_per_1024, (bool, np.bool_))
                and np.isfinite(diamond_veins_per_1024) and diamond_veins_per_1024 >= 0):
            raise ValueError(f"diamond_veins_per_1024 must be a number >= 0, got {diamond_veins_per_1024!r}")
        self.task, self.obs_mode, self.size = task, obs_mode, size
        self.max_steps, self.radius, self.render_mode = int(max_steps), int(radius), render_mode
        self.diamond_veins_per_1024 = float(diamond_veins_per_1024)
        self.end_on_success = bool(end_on_success)
        self.task_block = LADDER[VOXELMINE_TASKS.index(task)]
        self.want_voxels = obs_mode in ("voxels", "both")
        self.want_rgb = obs_mode in ("rgb", "both")
        n = 2 * self.radius + 1
        W, H, D = size
        obs = {}
        if self.want_voxels:
            obs["voxels"] = spaces.Box(0, NUM_BLOCK_IDS - 1, (n, n, n), np.uint8)
        if self.want_rgb:
            obs["rgb"] = spaces.Box(0, 255, (64, 64, 3), np.uint8)
        obs["position"] = spaces.Box(0, max(size) - 1, (3,), np.int32)
        obs["facing"] = spaces.Discrete(4)
        obs["inventory"] = spaces.Box(0, INV_MAX, (5,), np.int32)
        obs["health"] = spaces.Box(0, MAX_HEALTH, (1,), np.int32)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Discrete(len(VOXELMINE_ACTIONS))
        # padded grid: P cells of border; sides/bottom bedrock (unbreakable), above sky (air)
        self.P = P = 12
        self._shape = (W + 2 * P, H + 2 * P, D + 2 * P)
        self._sy, self._sx = self._shape[2], self._shape[1] * self._shape[2]
        # visibility bit-sets over the n^3 cube, bit index = dx*n*n + dy*n + dz
        self._n = n
        idx = np.arange(n ** 3).reshape(n, n, n)
        dx, dy, dz = np.unravel_index(idx, (n, n, n))

        def bits(mask):
            return int.from_bytes(np.packbits(mask.ravel(), bitorder="little").tobytes(), "little")
        self._full = (1 << n ** 3) - 1
        self._m_zlo, self._m_zhi = bits(dz > 0), bits(dz < n - 1)
        self._m_ylo, self._m_yhi = bits(dy > 0), bits(dy < n - 1)
        c = self.radius
        self._seed_bits = (1 << (c * n * n + c * n + c)) | (1 << (c * n * n + (c + 1) * n + c))
        self._nbytes = (n ** 3 + 7) // 8
        self._rays = None
        self.grid = None

    # -- helpers -------------------------------------------------------------------------------
    @property
    def world(self):
        """(W, H, D) writable view of the true block ids (no padding). After writing to it, call
        set_block or set_agent (they refresh the cached observation)."""
        P = self.P
        W, H, D = self.size
        return self.grid[P:P + W, P:P + H, P:P + D]

    @property
    def agent_pos(self):
        """Feet cell (x, y, z) in world coordinates (self.x/y/z are padded grid indices)."""
        return (self.x - self.P, self.y - self.P, self.z - self.P)

    def set_block(self, x, y, z, block):
        """Set a world cell (for tests/tools); invalidates the observation cache."""
        self.grid[x + self.P, y + self.P, z + self.P] = block
        self._version += 1

    def set_agent(self, x, y, z, facing=None):
        """Teleport the agent (for tests/tools); no gravity is applied until the next step."""
        self.x, self.y, self.z = int(x) + self.P, int(y) + self.P, int(z) + self.P
        if facing is not None:
            self.facing = int(facing) % 4
        self._version += 1

    # -- gym API ---------------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        seed = as_seed(seed)
        super().reset(seed=seed)
        # world w = the world of reset(seed=w); an unseeded reset draws w from TRAIN_WORLDS, so a
        # training stream never meets an evaluation world (the seed discipline above)
        self.world_seed = int(seed) if seed is not None else int(self.np_random.integers(len(TRAIN_WORLDS)))
        wrng = np.random.default_rng(self.world_seed)
        world, (x, y, z) = generate_world(wrng, self.size, self.diamond_veins_per_1024)
        P = self.P
        W, H, D = self.size
        g = np.full(self._shape, BEDROCK, np.uint8)
        g[:, P + H:, :] = AIR  # sky above the world
        g[P:P + W, P:P + H, P:P + D] = world
        self.grid = g
        self._flat = g.reshape(-1)
        self.x, self.y, self.z = x + P, y + P, z + P
        self.facing = int(wrng.integers(0, 4))
        self.inventory = [0, 0, 0, 0, 0]
        self.health, self.breath = MAX_HEALTH, MAX_BREATH
        self.steps = 0
        self._dig_cell, self._dig_count = None, 0
        self._flows = []  # [frontier cells, hops left, steps to next hop]
        self._version = 0
        self._cache_key, self._cache_vox = None, None
        self.collected_at = {}
        self.died, self.death_cause, self.success, self._done = False, None, False, False
        self._known = np.zeros(self._shape, bool) if self.render_mode else None
        return self._obs(), self._info()

    def step(self, action):
        a = int(action) if _is_int(action) else -1  # 3.0, np.float32(2) and True are not actions
        if not 0 <= a < 10:
            raise ValueError(f"invalid action {action!r}; allowed: 0..9 = "
                             + ", ".join(f"{i} {n}" for i, n in enumerate(VOXELMINE_ACTIONS)))
        if self.grid is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("episode is over; call reset()")
        g = self.grid
        x, y, z = self.x, self.y, self.z
        reward = 0.0
        self.steps += 1
        if a < A_DIG_F or a > A_DIG_UP:
            self._dig_cell = None
        swam = False
        if a == A_FORWARD:
            dx, dz = FACING_DIRS[self.facing]
            nx, nz = x + dx, z + dz
            feet, head = g[nx, y, nz], g[nx, y + 1, nz]
            if not IS_SOLID[feet] and not IS_SOLID[head]:
                self.x, self.z = nx, nz
                if feet == LAVA or head == LAVA:
                    self._die("lava")
            elif (IS_SOLID[feet] and not IS_SOLID[head] and not IS_SOLID[g[nx, y + 2, nz]]
                  and not IS_SOLID[g[x, y + 2, z]] and y + 2 < self.P + self.size[1]):
                self.x, self.y, self.z = nx, y + 1, nz  # one-block step up
                if head == LAVA or g[nx, y + 2, nz] == LAVA or g[x, y + 2, z] == LAVA:
                    self._die("lava")
        elif a == A_LEFT:
            self.facing = (self.facing - 1) % 4
        elif a == A_RIGHT:
            self.facing = (self.facing + 1) % 4
        elif A_DIG_F <= a <= A_DIG_UP:  # (noop falls through: it changes nothing)
            cell = dig_cell(a, (x, y, z), self.facing)
            b = int(g[cell])
            hard = HARDNESS[b]
            if hard:
                if self._dig_cell == cell:
                    self._dig_count += 1
                else:
                    self._dig_cell, self._dig_count = cell, 1
                if self._dig_count >= hard:
                    self._dig_cell = None
                    g[cell] = AIR
                    self._version += 1
                    slot = _ITEM_SLOT[b]
                    self.inventory[slot] = min(INV_MAX, self.inventory[slot] + 1)
                    item = INVENTORY_ITEMS[slot]
                    if item in LADDER and item not in self.collected_at:
                        self.collected_at[item] = self.steps
                        reward += 1.0
                        if item == self.task_block:
                            self.success = True
                    self._maybe_lava_flow(cell)
            else:
                self._dig_cell = None
        elif a == A_PLACE:
            dx, dz = FACING_DIRS[self.facing]
            cell = (x + dx, y, z + dz)
            if not IS_SOLID[g[cell]] and self._take_block():
                g[cell] = self._placed
                self._version += 1
        elif a == A_UP:
            above = g[x, y + 2, z]
            if y + 2 < self.P + self.size[1] and not IS_SOLID[above]:
                if g[x, y, z] == WATER:
                    self.y = y + 1
                    swam = True
                elif IS_SOLID[g[x, y - 1, z]] and self._take_block():
                    g[x, y, z] = self._placed
                    self._version += 1
                    self.y = y + 1
                if self.y != y and above == LAVA:
                    self._die("lava")
        won = self.success and self.end_on_success
        if not won:  # a success ends the step before any hazard can strike
            if not self.died:
                self._gravity(swam)
            if self._flows and not self.died:
                self._lava_update()
            if not self.died:
                self._health_update()
        if self.died:
            reward -= 1.0
        terminated = self.died or won
        truncated = (not terminated) and self.steps >= self.max_steps
        self._done = terminated or truncated
        return self._obs(), reward, terminated, truncated, self._info()

    # -- dynamics --------------------------------------------------------------------------------
    def _take_block(self):
        for slot, blk in ((0, DIRT), (1, STONE)):
            if self.inventory[slot] > 0:
                self.inventory[slot] -= 1
                self._placed = blk
                return True
        return False

    def _die(self, cause):
        if not self.died:
            self.died, self.death_cause, self.health = True, cause, 0

    def _gravity(self, swam):
        g = self.grid
        x, y, z = self.x, self.y, self.z
        if g[x, y, z] == WATER:
            if not swam and not IS_SOLID[g[x, y - 1, z]]:  # sink one cell per step
                self.y = y - 1
                if g[x, y - 1, z] == LAVA:
                    self._die("lava")
            return
        fall, y0 = 0, y
        while not IS_SOLID[g[x, y - 1, z]]:
            y -= 1
            fall += 1
            b = g[x, y, z]
            if b == LAVA:
                self.y = y
                self._die("lava")
                return
            if b == WATER:  # water breaks the fall: the agent stops in it, unhurt
                fall = 0
                break
        if y != y0:
            self.y = y
            self._version += 1
            if fall > SAFE_FALL:
                self.health -= fall - SAFE_FALL
                if self.health <= 0:
                    self._die("fall")

    def _maybe_lava_flow(self, cell):
        g = self.grid
        x, y, z = cell
        if LAVA in (g[x + 1, y, z], g[x - 1, y, z], g[x, y, z + 1], g[x, y, z - 1], g[x, y + 1, z]):
            g[cell] = LAVA  # flows into the opened cell at once ...
            # ... then slowly (+1: _lava_update runs later in this same step)
            self._flows.append([[cell], LAVA_HOPS, LAVA_HOP_DELAY + 1])
            self._check_in_lava()

    def _lava_update(self):
        g = self.grid
        keep = []
        for fl in self._flows:
            fl[2] -= 1
            if fl[2] > 0:
                keep.append(fl)
                continue
            new = []
            for (x, y, z) in fl[0]:
                if g[x, y, z] != LAVA:  # plugged
                    continue
                for c in ((x + 1, y, z), (x - 1, y, z), (x, y, z + 1), (x, y, z - 1), (x, y - 1, z)):
                    if g[c] == AIR:
                        g[c] = LAVA
                        new.append(c)
            if new:
                self._version += 1
            fl[0], fl[1], fl[2] = new, fl[1] - 1, LAVA_HOP_DELAY
            if new and fl[1] > 0:
                keep.append(fl)
        self._flows = keep
        self._check_in_lava()

    def _check_in_lava(self):
        g = self.grid
        if g[self.x, self.y, self.z] == LAVA or g[self.x, self.y + 1, self.z] == LAVA:
            self._die("lava")

    def _health_update(self):
        if self.grid[self.x, self.y + 1, self.z] == WATER:
            if self.breath > 0:
                self.breath -= 1
            else:
                self.health -= 1
                if self.health <= 0:
                    self._die("drowning")
                return
        else:
            self.breath = MAX_BREATH
        if self.health < MAX_HEALTH and self.steps % REGEN_EVERY == 0:
            self.health += 1

    # -- observation -----------------------------------------------------------------------------
    def _visible_cube(self):
        """(cube, vis): the (n, n, n) true block ids around the feet and the visibility mask.

        Flood fill from the agent's two cells through open (air/water) cells inside the cube,
        then one more dilation to add the blocks touching them; done on 729-bit Python ints
        (shift = move one cell), ~10x faster than numpy on such a small array."""
        r, n = self.radius, self._n
        x, y, z = self.x, self.y, self.z
        cube = self.grid[x - r:x + r + 1, y - r:y + r + 1, z - r:z + r + 1]
        op = int.from_bytes(np.packbits(IS_TRANSPARENT[cube].ravel(), bitorder="little").tobytes(),
                            "little")
        zlo, zhi, ylo, yhi, full, nn = self._m_zlo, self._m_zhi, self._m_ylo, self._m_yhi, self._full, n * n
        reach = self._seed_bits & op
        while True:
            d = (reach | ((reach & zhi) << 1) | ((reach & zlo) >> 1) | ((reach & yhi) << n)
                 | ((reach & ylo) >> n) | ((reach << nn) & full) | (reach >> nn))
            d &= op
            if d == reach:
                break
            reach = d
        vis = (reach | ((reach & zhi) << 1) | ((reach & zlo) >> 1) | ((reach & yhi) << n)
               | ((reach & ylo) >> n) | ((reach << nn) & full) | (reach >> nn))
        vmask = np.unpackbits(np.frombuffer(vis.to_bytes(self._nbytes, "little"), np.uint8),
                              bitorder="little", count=n ** 3).reshape(n, n, n).view(bool)
        return cube, vmask

    def _voxels(self):
        key = (self.x, self.y, self.z, self._version)
        if key != self._cache_key:
            cube, vis = self._visible_cube()
            self._cache_vox = np.where(vis, cube, np.uint8(UNKNOWN))
            self._cache_key = key
            if self._known is not None:
                r = self.radius
                self._known[self.x - r:self.x + r + 1, self.y - r:self.y + r + 1,
                            self.z - r:self.z + r + 1] |= vis
        return self._cache_vox

    def _obs(self):
        P = self.P
        o = {}
        if self.want_voxels:
            o["voxels"] = self._voxels().copy()
        elif self._known is not None:
            self._voxels()
        if self.want_rgb:
            o["rgb"] = self.render_first_person()
        o["position"] = np.array((self.x - P, self.y - P, self.z - P), np.int32)
        o["facing"] = self.facing
        o["inventory"] = np.array(self.inventory, np.int32)
        o["health"] = np.array((max(0, self.health),), np.int32)
        return o

    def _info(self):
        return {"success": self.success, "died": self.died, "death_cause": self.death_cause,
                "collected_at": {BLOCK_NAMES[k]: v for k, v in self.collected_at.items()},
                "steps": self.steps}

    # -- rendering -------------------------------------------------------------------------------
    def render_first_person(self):
        """(64, 64, 3) uint8 first-person view: one gather of precomputed ray voxels + argmax."""
        if self._rays is None:
            sx, sy = self._sx, self._sy
            self._rays = []
            for t in _ray_tables():
                o = t["off"]
                flat = (o[..., 0] * sx + o[..., 1] * sy + o[..., 2]).astype(np.int64)
                valid = np.isfinite(t["dist"])
                # beyond the view distance: point at a known air cell (the eye's own head cell)
                flat = np.where(valid, flat, flat[:, :1])
                self._rays.append((flat, t))
        flat, t = self._rays[self.facing]
        base = self.x * self._sx + self.y * self._sy + self.z
        vals = self._flat[flat + base]                                     # (P, L) block ids
        opaque = ~IS_TRANSPARENT[vals]
        hit = opaque.argmax(1)                                             # (P,)
        rows = np.arange(vals.shape[0])
        got = opaque[rows, hit]
        blk = vals[rows, hit]
        dist = t["dist"][rows, hit]
        shade = FACE_SHADE[t["face"][rows, hit]] * t["tex"][rows, hit]
        col = PALETTE[blk] * shade[:, None]
        # open sky above the agent: far/missed rays fade to sky (above the horizon) or haze;
        # underground they fade to dark
        if IS_SOLID[self.grid[self.x, self.y + 2:, self.z]].any():
            bg = np.broadcast_to(np.float32((14, 14, 18)), col.shape)
        else:
            bg = np.where(t["up"][:, None], PALETTE[AIR][None], np.float32((105, 130, 150)))
        fog = np.clip(dist / 10.0, 0.0, 1.0)[:, None] ** 1.5
        col = np.where(got[:, None], col * (1 - fog) + bg * fog, bg)
        wet = ((vals == WATER) & (np.arange(vals.shape[1])[None] < np.where(got, hit, 99)[:, None])).sum(1)
        if wet.any():
            a = np.minimum(wet, 4)[:, None] / 6.0
            col = col * (1 - a) + PALETTE[WATER] * a
        return col.reshape(64, 64, 3).astype(np.uint8)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        fp = np.repeat(np.repeat(self.render_first_person(), 4, 0), 4, 1)  # (256, 256, 3)
        side, top = self._map_panels()
        panel = np.concatenate([side, top], 0)
        h = fp.shape[0]
        if panel.shape[0] != h:
            idx = (np.arange(h) * panel.shape[0] // h)
            panel = panel[idx]
        return np.concatenate([fp, np.full((h, 4, 3), 255, np.uint8), panel], 1)

    def _map_panels(self):
        """Known-map panels: side view (x, y) at the agent's z, and top view (x, z) at the feet
        level (open cells pale, ores and lava from the floor to above the head shown);
        unknown = black, agent = red (pink: the cell it faces)."""
        P = self.P
        W, H, D = self.size
        known = self._known[P:P + W, P:P + H, P:P + D] if self._known is not None else None
        wv = self.world
        ax, ay, az = self.x - P, self.y - P, self.z - P
        if known is None:
            known = np.ones_like(wv, bool)
        ids = np.where(known, wv, UNKNOWN)
        side = PALETTE[ids[:, :, az]].transpose(1, 0, 2)[::-1]             # (H, W, 3): up is up
        side[H - 1 - ay, ax] = side[H - 2 - ay, ax] = (255, 0, 0)
        band = ids[:, max(0, ay - 1):ay + 3, :]                           # floor .. above head
        top_ids = ids[:, ay, :].copy()                                     # the feet level
        for k in range(band.shape[1]):                                     # ores in the band show
            ore = (band[:, k] >= IRON) & (band[:, k] <= DIAMOND) | (band[:, k] == LAVA)
            top_ids[ore] = band[:, k][ore]
        top = PALETTE[top_ids].transpose(1, 0, 2)                          # (D, W, 3)
        top[(top_ids == AIR).T] = (215, 205, 170)                          # known open cells
        top[az, ax] = (255, 0, 0)
        dx, dz = FACING_DIRS[self.facing]
        if 0 <= az + dz < D and 0 <= ax + dx < W:
            top[az + dz, ax + dx] = (255, 140, 140)
        s = 128 // max(W, H, D) if max(W, H, D) <= 128 else 1
        side = np.kron(side, np.ones((max(1, s), max(1, s), 1)))
        top = np.kron(top, np.ones((max(1, s), max(1, s), 1)))
        wmax = max(side.shape[1], top.shape[1])
        pad = lambda im: np.pad(im, ((0, 0), (0, wmax - im.shape[1]), (0, 0)))
        return pad(side).astype(np.uint8), pad(top).astype(np.uint8)


def save_voxelmine_figure(frame, path):
    """The VoxelMine frame (VoxelMineEnv.render) with its views titled and the known map's colour key."""
    key = [(BLOCK_NAMES[b], PALETTE[b]) for b in (STONE, DIRT, GRASS, IRON, GOLD, DIAMOND, LAVA, WATER, BEDROCK)]
    key += [("air (side view)", PALETTE[AIR]), ("known open cell", (215, 205, 170)), ("unknown", (0, 0, 0)), ("agent", (255, 0, 0)),
            ("cell it faces", (255, 140, 140))]
    return save_annotated_png(frame, path, [(0, 256, "first-person view (rendered)"),
                                     (260, frame.shape[1], "known map: side view\nabove, top-down below")], key)


# -- metrics (RWM paper, Section 4 "Evaluation Metrics", Table 1) ------------------------------
def _policy_fns(policy):
    """Policy calling convention, used by every agent in the repo:
    either an object with act(obs) -> int and optionally reset(env, obs) (called at the start
    of every episode with the unwrapped env and the first observation), or a plain callable
    policy(obs, env) -> int."""
    if hasattr(policy, "act"):
        reset = getattr(policy, "reset", None)
        return (lambda env, obs: reset(env, obs)) if reset else (lambda env, obs: None), \
            (lambda obs, env: policy.act(obs))
    if callable(policy):
        return (lambda env, obs: None), policy
    raise ValueError("policy must have act(obs) (and optionally reset(env, obs)) or be a "
                     "callable policy(obs, env) -> action")


def _run_episode(env, policy, seed):
    reset, act = _policy_fns(policy)
    obs, info = env.reset(seed=seed)
    reset(env.unwrapped, obs)
    ret, done = 0.0, False
    while not done:
        obs, r, term, trunc, info = env.step(act(obs, env.unwrapped))
        ret += r
        done = term or trunc
    return {"success": bool(info["success"]), "died": bool(info["died"]), "length": info["steps"],
            "return": ret, "death_cause": info["death_cause"], "collected_at": info["collected_at"]}


def _metrics(eps, key_len="length"):
    n = len(eps)
    succ = [e for e in eps if e["success"]]
    return {"episodes": n,
            "SR": len(succ) / n,                                              # success rate
            "SL": float(np.mean([e[key_len] for e in succ])) if succ else float("nan"),
            "SVR": sum(not e["died"] for e in eps) / n}                       # survival rate


def evaluate(policy, task="diamond", episodes=100, seed=EVAL_WORLDS_START, max_steps=3000, **env_kwargs):
    """SR / SL / SVR of `policy` on `task` (RWM paper Table 1), as fractions in [0, 1].

    Episode i runs on world seed + i (default: the evaluation worlds, see EVAL_WORLDS_START).
    SR = successful episodes / episodes; SL = mean steps to success over successful episodes (nan
    if none); SVR = episodes not ended by death / episodes. With end_on_success=True (the default)
    a success ends the episode, so it counts as survival; Table 1's SVR, alive at the end of the
    time budget, needs end_on_success=False (evaluate_ladder). `policy`: see _policy_fns (object
    with act(obs) and optional reset(env, obs), or a callable (obs, env) -> action). Returns a dict
    with SR, SL, SVR, episodes, mean_return and per_episode (list of dicts: success, died, length,
    return, death_cause, collected_at)."""
    if task not in VOXELMINE_TASKS:
        raise ValueError(f"unknown task {task!r}; allowed: {', '.join(VOXELMINE_TASKS)}")
    if not (_is_int(episodes) and episodes >= 1):
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    env = gym.make(VOXELMINE_ID, task=task, max_steps=max_steps, **env_kwargs)
    eps = [_run_episode(env, policy, seed + i) for i in range(int(episodes))]
    env.close()
    out = _metrics(eps)
    out.update(task=task, mean_return=float(np.mean([e["return"] for e in eps])), per_episode=eps)
    return out


def ladder_metrics(per_episode):
    """{task: {SR, SL, SVR, episodes}} from episodes played to the time budget (evaluate_ladder).

    RWM Section 4, "Evaluation Metrics": task T succeeds if T was collected (SL: the step of its
    first collection); SVR is the share of episodes in which the agent is alive at the end of the
    time budget, the same for every task, so an episode that collects diamond and then dies counts
    for SR and against SVR (SVR < SR is possible, as in the paper's Table 1)."""
    out = {}
    for t in VOXELMINE_TASKS:
        eps = [{"success": t in e["collected_at"], "died": e["died"],
                "length": e["collected_at"].get(t, e["length"])} for e in per_episode]
        out[t] = _metrics(eps)
    return out


def evaluate_ladder(policy, episodes=100, seed=EVAL_WORLDS_START, max_steps=3000, **env_kwargs):
    """All four tasks from the same episodes: {task: {SR, SL, SVR, episodes}}.

    Episodes run with task="diamond", end_on_success=False: each is played to the time budget
    (or death), whatever it collects. Exact for policies that do not look at the task or the
    reward (random, ScriptedMiner): the task-T episode succeeds iff T is collected, at that step."""
    ev = evaluate(policy, "diamond", episodes, seed, max_steps, end_on_success=False, **env_kwargs)
    return ladder_metrics(ev["per_episode"])


class RandomMiner:
    """Uniform random actions from its own generator (re-seeded with `seed` + episode count)."""

    def __init__(self, seed=0, n_actions=len(VOXELMINE_ACTIONS)):
        self.seed, self.n, self.k = seed, n_actions, 0
        self.rng = np.random.default_rng(seed)

    def reset(self, env=None, obs=None):
        self.rng = np.random.default_rng((self.seed, self.k))
        self.k += 1

    def act(self, obs):
        return int(self.rng.integers(self.n))


# -- moves of the scripted agents (ScriptedMiner below, rwm.PathExecutor) ----------------------------
def tunnel_step(head_solid, head_safe, feet_solid, feet_safe, can_step):
    """One action of a 2-high tunnel into the cells ahead: dig the head block, then the feet block,
    then step forward. *_solid: that block is solid; *_safe: it may be dug (the caller's safety
    rule); can_step: the step forward is safe. -> A_DIG_FH, A_DIG_F, A_FORWARD or None (blocked)."""
    if head_solid:
        return A_DIG_FH if head_safe else None
    if feet_solid:
        return A_DIG_F if feet_safe else None
    return A_FORWARD if can_step else None


def climb_step(above_solid, above_safe, can_pillar):
    """One action up a vertical shaft: dig the block above the head (if above_safe), else pillar up
    (can_pillar: a block in the inventory and room above). -> A_DIG_UP, A_UP or None (blocked)."""
    if above_solid:
        return A_DIG_UP if above_safe else None
    return A_UP if can_pillar else None


def plug_lava(lava_ahead, inventory):
    """The lava escape's first move: lava flowing in from the cell in front at feet level is plugged
    with a dirt or stone block from the inventory. -> A_PLACE or None (then flee)."""
    return A_PLACE if lava_ahead and inventory[0] + inventory[1] > 0 else None


class ScriptedMiner:
    """A hand-written reference miner that uses only the observations (the upper-bound row).

    Heuristic, in priority order each step:
      1. Lava next to the feet/head (it is flowing in): plug it with place_forward if it is in
         front at feet level, else flee 4 cells the other way.
      2. Target ore: the nearest known iron/gold/diamond whose material is not yet in the
         inventory (diamond first, then gold, then iron) within 12 cells: turn to it, tunnel
         towards it (staircase down / dig up + pillar up for height) and dig it. A target that
         cannot be reached or takes more than 80 steps is dropped.
      3. Staircase down to the mining depth (feet y = `mine_y`, default 4, diamonds lie in
         y 1-6): dig head and feet in front, step forward, dig down, repeat; turn right at the
         world border or where the way is unsafe.
      4. Branch-mine at that depth: 2-high tunnels along x in lanes 3 cells apart in z (a
         boustrophedon over the world, from the lane nearest the agent), so every block of the
         4-high band y 3-6 around the tunnels gets exposed.
    Safety rules ("avoid known lava"; a cell once seen as lava counts as lava even after it is
    plugged): never dig a block that has known lava beside or above it
    (the lava would flow in), never step where the floor ahead is lava or a known drop > 3 or
    an unknown drop, never dig down when the cell under the floor is known lava. Hidden lava
    (unknown until exposed) still kills it sometimes. After 8 steps without progress it takes a
    random action to get unstuck.
    """

    def __init__(self, mine_y=4, seed=0, reach=12):
        self.mine_y, self.seed, self.reach, self.k = mine_y, seed, reach, 0

    def reset(self, env, obs):
        self.W, self.H, self.D = env.size
        self.R = env.radius
        self.m = np.full(env.size, UNKNOWN, np.uint8)  # fused known map (what the agent saw)
        self.hot = np.zeros(env.size, bool)             # cells ever seen as lava (even if plugged)
        self.rng = np.random.default_rng((self.seed, self.k))
        self.k += 1
        self.need_down, self.flee, self.flee_dir = False, 0, 0
        self.target, self.target_steps, self.blacklist, self.ores = None, 0, set(), set()
        self.last_pos, self.last_action, self.stuck = None, None, 0
        self.wps, self.wp_steps = None, 0  # branch-mine waypoints (x, z) at the mining depth

    # -- map ------------------------------------------------------------------------------------
    def _update(self, obs):
        x, y, z = (int(v) for v in obs["position"])
        R, W, H, D = self.R, self.W, self.H, self.D
        vox = obs["voxels"]
        x0, y0, z0 = x - R, y - R, z - R
        ax, ay, az = max(0, x0), max(0, y0), max(0, z0)
        bx, by, bz = min(W, x + R + 1), min(H, y + R + 1), min(D, z + R + 1)
        sub = vox[ax - x0:bx - x0, ay - y0:by - y0, az - z0:bz - z0]
        view = self.m[ax:bx, ay:by, az:bz]
        known = sub != UNKNOWN
        view[known] = sub[known]
        self.hot[ax:bx, ay:by, az:bz] |= sub == LAVA
        ore = (sub >= IRON) & (sub <= DIAMOND)
        if ore.any():
            for i, j, k in zip(*np.nonzero(ore)):
                self.ores.add((int(i) + ax, int(j) + ay, int(k) + az))

    def get(self, x, y, z):
        if x < 0 or z < 0 or y < 0 or x >= self.W or z >= self.D:
            return BEDROCK
        if y >= self.H:
            return AIR
        return LAVA if self.hot[x, y, z] else int(self.m[x, y, z])

    def solid(self, b):
        return b == UNKNOWN or IS_SOLID[b]

    def lava_adj(self, x, y, z):
        """Known lava beside or above cell (x, y, z): digging it would let lava flow in."""
        g = self.get
        return LAVA in (g(x + 1, y, z), g(x - 1, y, z), g(x, y, z + 1), g(x, y, z - 1), g(x, y + 1, z))

    # -- moves (each returns an action or None = not possible / unsafe) --------------------------
    def turn_to(self, fdir):
        return A_RIGHT if (fdir - self.f) % 4 in (1, 2) else A_LEFT

    def tunnel(self, fdir):
        """One step of a 2-high tunnel towards facing fdir: turn, dig head, dig feet or step;
        None if that way is blocked or unsafe (checked before turning)."""
        a = self._tunnel(fdir)
        if a is not None and self.f != fdir:
            return self.turn_to(fdir)
        return a

    def _tunnel(self, fdir):
        x, y, z = self.p
        dx, dz = FACING_DIRS[fdir]
        fx, fz = x + dx, z + dz
        if not (0 < fx < self.W - 1 and 0 < fz < self.D - 1):
            return None
        a, b = self.get(fx, y + 1, fz), self.get(fx, y, fz)
        if a == LAVA or b == LAVA:
            return None
        return tunnel_step(self.solid(a), a != BEDROCK and not self.lava_adj(fx, y + 1, fz),
                           self.solid(b), b != BEDROCK and not self.lava_adj(fx, y, fz), self._safe_drop(fx, y, fz))

    def _safe_drop(self, x, y, z):
        """Stepping onto column (x, z) from feet height y is safe: the floor below is known, no
        lava, at most SAFE_FALL blocks down."""
        for k in range(1, 6):
            c = self.get(x, y - k, z)
            if c == LAVA or c == UNKNOWN or (k > SAFE_FALL and not IS_SOLID[c]):
                return False
            if IS_SOLID[c]:
                break
        return True

    def dig_down(self):
        x, y, z = self.p
        b = self.get(x, y - 1, z)
        if b == BEDROCK or not self.solid(b) or self.lava_adj(x, y - 1, z) or self.get(x, y - 2, z) == LAVA:
            return None
        return A_DIG_DOWN

    def climb(self):
        x, y, z = self.p
        b = self.get(x, y + 2, z)
        if y + 2 >= self.H - 1 or b == LAVA:
            return None
        return climb_step(self.solid(b), b != BEDROCK and not self.lava_adj(x, y + 2, z), self.inv[0] + self.inv[1] > 0)

    def stair_down(self, fdir):
        if self.need_down:
            a = self.dig_down()
            if a is not None:
                return a
            self.need_down = False
        return self.tunnel(fdir)

    def approach(self, t):
        x, y, z = self.p
        dx, dy, dz = t[0] - x, t[1] - y, t[2] - z
        if dx == 0 and dz == 0:
            if dy < 0:
                return self.dig_down()
            if dy == 2 and not self.lava_adj(*t):
                return A_DIG_UP
            return self.climb()
        fdir = (FACING_DIRS.index((int(np.sign(dx)), 0)) if abs(dx) >= abs(dz)
                else FACING_DIRS.index((0, int(np.sign(dz)))))
        if abs(dx) + abs(dz) == 1 and dy in (0, 1):
            if self.lava_adj(*t):
                return None
            return self.turn_to(fdir) if self.f != fdir else (A_DIG_F if dy == 0 else A_DIG_FH)
        if dy > 1:
            return self.climb()
        if dy < 0:
            return self.stair_down(fdir)
        return self.tunnel(fdir)

    def _plan(self):
        """Waypoints of the branch-mine: lanes along x, 3 cells apart in z, alternating ends,
        starting with the lane nearest the agent and sweeping to +z, then back to -z."""
        x, _, z = self.p
        lanes = list(range(1, self.D - 1, 3))
        k = min(range(len(lanes)), key=lambda i: abs(lanes[i] - z))
        order = lanes[k:] + lanes[:k][::-1]
        far = self.W - 2 if x < self.W // 2 else 1
        wps = []
        for lz in order:
            near = 1 if far == self.W - 2 else self.W - 2
            wps += [(near, lz), (far, lz)] if wps else [(x, lz), (far, lz)]
            far = near
        return wps

    def branch(self):
        """Go to the waypoints in turn, tunnelling along the longer axis first (the other if
        that one is blocked); an unreachable waypoint (or one taking too long) is skipped."""
        if self.wps is None:
            self.wps, self.wp_steps = self._plan(), 0
        x, _, z = self.p
        while self.wps:
            wx, wz = self.wps[0]
            if (x, z) == (wx, wz) or self.wp_steps > 6 * (abs(wx - x) + abs(wz - z)) + 60:
                self.wps.pop(0)
                self.wp_steps = 0
                continue
            self.wp_steps += 1
            dirs = []
            if wx != x:
                dirs.append(3 if wx > x else 1)
            if wz != z:
                dirs.append(0 if wz > z else 2)
            if len(dirs) == 2 and abs(wz - z) > abs(wx - x):
                dirs.reverse()
            for fd in dirs:
                a = self.tunnel(fd)
                if a is not None:
                    return a
            self.wps.pop(0)
            self.wp_steps = 0
        self.wps = None  # swept everything: start again
        return A_RIGHT

    # -- policy ----------------------------------------------------------------------------------
    def act(self, obs):
        self._update(obs)
        x, y, z = self.p = tuple(int(v) for v in obs["position"])
        self.f, self.inv = int(obs["facing"]), obs["inventory"]
        moved = self.last_pos is not None and self.p != self.last_pos
        if moved:
            lx, ly, lz = self.last_pos
            if y < ly:
                self.need_down = False
            elif (x, z) != (lx, lz):
                self.need_down = True
                if self.flee:
                    self.flee -= 1
        a = self._decide()
        if a is None or (a in (A_LEFT, A_RIGHT) and not moved):
            self.stuck += 1
        elif a not in (A_LEFT, A_RIGHT):
            self.stuck = 0 if moved or a != self.last_action else self.stuck
        if a is None or self.stuck > 8:
            a = int(self.rng.choice([A_FORWARD, A_LEFT, A_RIGHT, A_DIG_F, A_DIG_FH, A_UP]))
            self.stuck = 0
        self.last_pos, self.last_action = self.p, a
        return a

    def _decide(self):
        x, y, z = self.p
        g = self.get
        dx, dz = FACING_DIRS[self.f]
        a = plug_lava(g(x + dx, y, z + dz) == LAVA, self.inv)  # 1. flowing lava next to us: plug ...
        if a is not None:
            return a
        for fd, (ddx, ddz) in enumerate(FACING_DIRS):  # ... or flee the other way
            if LAVA in (g(x + ddx, y, z + ddz), g(x + ddx, y + 1, z + ddz)):
                self.flee, self.flee_dir = 4, (fd + 2) % 4
        if g(x, y + 2, z) == LAVA and not self.flee:
            self.flee, self.flee_dir = 4, (self.f + 2) % 4
        if self.flee:
            a = self.tunnel(self.flee_dir)
            if a is not None:
                return a
            for fd in range(4):
                if fd != (self.flee_dir + 2) % 4 and self.tunnel(fd) is not None:
                    self.flee_dir = fd
                    return self.tunnel(fd)
            self.flee = 0
        # 2. ores
        if self.target is not None and (g(*self.target) not in (IRON, GOLD, DIAMOND)
                                        or self.target_steps > 80):
            if self.target_steps > 80:
                self.blacklist.add(self.target)
            self.target = None
        if self.target is None:
            best = None
            for o in list(self.ores):
                b = g(*o)
                if b not in (IRON, GOLD, DIAMOND):
                    self.ores.discard(o)
                    continue
                if o in self.blacklist or self.inv[_ITEM_SLOT[b]] > 0:
                    continue
                d = abs(o[0] - x) + abs(o[1] - y) + abs(o[2] - z)
                if d <= self.reach:
                    key = (-b, d)
                    if best is None or key < best[0]:
                        best = (key, o)
            if best is not None:
                self.target, self.target_steps = best[1], 0
        if self.target is not None:
            self.target_steps += 1
            a = self.approach(self.target)
            if a is not None:
                return a
            self.blacklist.add(self.target)
            self.target = None
        # 3. staircase down, 4. branch-mine
        if y > self.mine_y:
            a = self.stair_down(self.f)
            if a is None:
                return A_RIGHT
            return a
        if y < self.mine_y - 1:
            a = self.climb()
            if a is not None:
                return a
        return self.branch()



# -- python envs.py voxelmine --------------------------------------------------------------------
def voxelmine_bench(steps=20000, resets=50, frames=500, seed=0, size=32):
    """Speed on one core: voxels-mode steps/s (random actions, step only), reset ms, rgb
    frames/s (obs_mode="rgb" steps/s). Returns a dict."""
    out = {}
    env = VoxelMineEnv(size=size, max_steps=10 ** 9)
    t0 = time.perf_counter()
    for i in range(resets):
        env.reset(seed=seed + i)
    out["reset_ms"] = (time.perf_counter() - t0) / resets * 1e3
    for mode, n, key in (("voxels", steps, "voxels_steps_per_s"), ("rgb", frames, "rgb_frames_per_s")):
        env = VoxelMineEnv(obs_mode=mode, size=size, max_steps=10 ** 9)
        env.reset(seed=seed)
        acts = np.random.default_rng(seed).integers(0, len(VOXELMINE_ACTIONS), n)
        dt = 0.0
        t0 = time.perf_counter()
        for a in acts:
            _, _, term, trunc, _ = env.step(int(a))
            if term or trunc:
                dt += time.perf_counter() - t0
                env.reset()
                t0 = time.perf_counter()
        out[key] = n / (dt + time.perf_counter() - t0)
    return out


def voxelmine_main(argv=None):
    p = argparse.ArgumentParser(prog="python envs.py voxelmine",
                                description="Random and scripted miners in VoxelMine: SR/SL/SVR per task, "
                                            "steps/s and a GIF; --bench prints the speed figures.")
    p.add_argument("--episodes", type=int, default=100, help="seeded episodes per agent")
    p.add_argument("--seed", type=int, default=EVAL_WORLDS_START,
                   help="first world (episode i plays world seed + i; default: the evaluation worlds)")
    p.add_argument("--max-steps", type=int, default=3000, help="time budget per episode")
    p.add_argument("--size", type=int, default=32, help="world side (W = H = D)")
    p.add_argument("--gif-steps", type=int, default=300, help="frames of the scripted-miner GIF (0: none)")
    p.add_argument("--out", default="runs/envs/voxelmine",
                   help="output folder: random.json and scripted.json (Table 1 rows, read by rwm.py table) "
                        "and the GIF")
    p.add_argument("--bench", action="store_true", help="only print the speed figures")
    p.add_argument("--frame", default="", help="also save the GIF's last frame, titled and with a colour key, as this PNG (docs/rwm.md's image)")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.max_steps < 1 or args.size < 16:
        p.error("need --episodes >= 1, --max-steps >= 1, --size >= 16")
    if args.bench:
        b = voxelmine_bench(seed=args.seed, size=args.size)
        print(f"voxelmine {args.size}^3, one core: voxels {b['voxels_steps_per_s']:,.0f} steps/s | "
              f"reset {b['reset_ms']:.1f} ms | rgb {b['rgb_frames_per_s']:,.0f} frames/s")
        return b
    results = {}
    for name, agent in (("random", RandomMiner(args.seed)), ("scripted", ScriptedMiner(seed=args.seed))):
        t0 = time.perf_counter()
        ev = evaluate(agent, "diamond", args.episodes, args.seed, args.max_steps,
                      end_on_success=False, size=args.size)
        dt = time.perf_counter() - t0
        res = results[name] = ladder_metrics(ev["per_episode"])
        n = sum(e["length"] for e in ev["per_episode"])
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, f"{name}.json"), "w") as f:
            json.dump({"agent": name, "episodes": args.episodes, "max_steps": args.max_steps,
                       "seeds": [args.seed, args.seed + args.episodes - 1], "wall_s": dt, "table1": res,
                       "death_causes": dict(collections.Counter(e["death_cause"] for e in ev["per_episode"]
                                                                if e["died"]))}, f, indent=1)
        print(f"\n{name} agent, {args.episodes} episodes (seeds {args.seed}..{args.seed + args.episodes - 1}), "
              f"max_steps {args.max_steps}, {args.size}^3: {n / dt:,.0f} steps/s (agent + env, one core)")
        print(f"{'task':8s} {'SR %':>6s} {'SL':>7s} {'SVR %':>6s}")
        for t in VOXELMINE_TASKS:
            r = res[t]
            sl = "-" if np.isnan(r["SL"]) else f"{r['SL']:.0f}"
            print(f"{t:8s} {100 * r['SR']:6.1f} {sl:>7s} {100 * r['SVR']:6.1f}")
    b = voxelmine_bench(steps=5000, resets=10, frames=200, seed=args.seed, size=args.size)
    print(f"\nspeed (one core): voxels {b['voxels_steps_per_s']:,.0f} steps/s | reset {b['reset_ms']:.1f} ms"
          f" | rgb {b['rgb_frames_per_s']:,.0f} frames/s")
    if args.gif_steps > 0:
        env = VoxelMineEnv(size=args.size, render_mode="rgb_array", max_steps=args.gif_steps)
        agent = ScriptedMiner(seed=args.seed)
        obs, _ = env.reset(seed=args.seed)
        agent.reset(env, obs)
        frames, done = [env.render()], False
        while not done:
            obs, _, term, trunc, _ = env.step(agent.act(obs))
            frames.append(env.render())
            done = term or trunc
        path = os.path.join(args.out, "scripted_miner.gif")
        save_gif(frames, path)
        print(f"wrote {path} ({len(frames)} frames)")
        if args.frame:
            save_voxelmine_figure(frames[-1], args.frame)
            print(f"wrote {args.frame}")
    return results


if __name__ == "__main__":
    commands = {"playroom": playroom_main, "voxelmine": voxelmine_main}
    if len(sys.argv) < 2 or sys.argv[1] not in commands or sys.argv[1] in ("-h", "--help"):
        print(__doc__.strip())
        print("\nusage: python envs.py {playroom,voxelmine} [--help]")
        sys.exit(0 if len(sys.argv) > 1 and sys.argv[1] in ("-h", "--help") else 2)
    commands[sys.argv[1]](sys.argv[2:])

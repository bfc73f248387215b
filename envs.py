"""Environments for the two papers, both gymnasium envs, numpy + pymunk only.

- PlayroomEnv ("Playroom-v0"): the 3D-projected room of *Active World Model Learning with Progress
  Curiosity* (Kim et al., ICML 2020), Section 3 and Figure 1. Read with
  ../shared/papers/000_e8d981ff6e8a77af.txt.
- VoxelMineEnv ("VoxelMine-v0"): the small Minecraft-like world of the RWM paper
  (../shared/papers/002_d702232afccf10d0.txt, Sections 3.1.1 and 4).

Run: python envs.py playroom     (random gaze: steps/s for both observation modes, a GIF)
     python envs.py voxelmine    (random and scripted miners: SR/SL/SVR, steps/s, a GIF)
"""
import argparse
import array
import math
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

    def clip(self, p):
        """Clip a point to where an agent centre may be (inside the walls)."""
        cx, cz = self.c
        return (min(max(p[0], cx - INNER), cx + INNER), min(max(p[1], cz - INNER), cz + INNER))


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
        return self.area.clip(p) == p and all(
            math.hypot(p[0] - a[0], p[1] - a[1]) > AGENT_R + AUX_R + margin for a in self.aux)


class Static(Behavior):
    """An agent that never moves. Predictable: everything once seen (its position is the input).
    Stochastic: a random position per episode (still static)."""

    def reset(self):
        return [self.uniform_point(0.3) if self.stochastic else self.area.local(-0.5, 0.3)]

    def targets(self, pos, gazed):
        return pos


class Periodic(Behavior):
    """An agent on a circle of radius 1 m around the area centre at constant speed.
    Predictable: the whole future from two views (phase and direction). Deterministic: period 40
    steps from phase 0. Stochastic: random phase, period in [32, 48] steps, and 1 cm jitter per step."""

    RADIUS = 1.0

    def reset(self):
        self.t = 0
        self.period = float(self.rng.integers(32, 49)) if self.stochastic else 40.0
        self.phase = self.rng.uniform(0, 2 * math.pi) if self.stochastic else 0.0
        return [self._at(0)]

    def _at(self, t):
        a = self.phase + 2 * math.pi * t / self.period
        return self.area.local(self.RADIUS * math.cos(a), self.RADIUS * math.sin(a))

    def targets(self, pos, gazed):
        self.t += 1
        p = self._at(self.t)
        if self.stochastic:
            p = (p[0] + 0.01 * self.rng.standard_normal(), p[1] + 0.01 * self.rng.standard_normal())
        return [p]


class Noise(Behavior):
    """White noise: the displacement is redrawn i.i.d. every step (Gaussian, 0.15 m per axis).
    Unpredictable beyond 'stays near where it was': no learner can beat the noise floor.
    Stochastic: the step's std is itself redrawn per step in [0.05, 0.3] m."""

    def reset(self):
        return [self.uniform_point()]

    def targets(self, pos, gazed):
        s = self.rng.uniform(0.05, 0.3) if self.stochastic else 0.15
        for _ in range(10):  # redraw a step that would leave the area or enter an object
            dx, dz = s * self.rng.standard_normal(2)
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
    """Animate, contingent on the gaze: hides behind an occluder and comes out towards the curious
    agent while the gaze is on its quadrant, hiding again when the gaze leaves. Predictable only by
    looking: its state depends on the learner's own actions (a in the model's input). Deterministic:
    reacts at once, always around the occluder's left side, 0.25 m/step. Stochastic: a random 0-5
    step delay before each reaction, a random side per emergence, speed in [0.15, 0.35] m/step."""

    animate = True
    HIDE, SIDE, OUT = (1.0, 0.0), (0.2, 0.95), (-0.8, 0.0)  # (radial, tangential) way points

    def reset(self):
        self.progress, self.delay, self.was_gazed, self.side, self.speed = 0.0, 0, False, 1.0, 0.25
        return [self.area.local(*self.HIDE)]

    def path_point(self, s):
        """Point at arc parameter s in [0, 2] on hide -> side -> out."""
        (r0, t0), (r1, t1), (r2, t2) = self.HIDE, self.SIDE, self.OUT
        t1 *= self.side
        if s <= 1.0:
            return self.area.local(r0 + (r1 - r0) * s, t0 + (t1 - t0) * s)
        s -= 1.0
        return self.area.local(r1 + (r2 - r1) * s, t1 + (t2 - t1) * s)

    def targets(self, pos, gazed):
        if gazed != self.was_gazed:  # the gaze arrived or left: (maybe) wait, then react
            self.was_gazed = gazed
            if self.stochastic:
                self.delay = int(self.rng.integers(0, 6))
                self.speed = self.rng.uniform(0.15, 0.35)
                if gazed and self.progress == 0.0:
                    self.side = 1.0 if self.rng.random() < 0.5 else -1.0
        if self.delay > 0:
            self.delay -= 1
            return pos
        ds = self.speed / 1.2  # each of the two path legs is ~1.2 m long
        self.progress = min(self.progress + ds, 2.0) if gazed else max(self.progress - ds, 0.0)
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

    # -- gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """options: {"aux": (4 * N_AUX, 2) array} places the auxiliary objects (validation cases),
        {"gaze_deg": float} sets the initial gaze."""
        super().reset(seed=seed)
        options = options or {}
        self.aux = np.array(options.get("aux", self.default_aux), dtype=np.float64).reshape(4 * N_AUX, 2)
        self.behaviors = [BEHAVIOR_CLASSES[b](area, [tuple(p) for p in self.aux[N_AUX * k:N_AUX * (k + 1)]],
                                              self.stochastic, self.np_random)
                          for k, (area, b) in enumerate(zip(self.areas, self.quadrant_behaviors))]
        self.pos = [[0.0, 0.0] for _ in range(N_SLOTS)]  # true (x, z) per slot; absent slots stay 0
        for k, beh in enumerate(self.behaviors):
            for s, p in zip(self.groups[k], beh.reset()):
                self.pos[s] = [float(p[0]), float(p[1])]
        self.space = self._build_space()
        self.gaze_deg = float(options.get("gaze_deg", 12.0 * self.np_random.integers(30)))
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
        """Quadrant whose area centre lies within the FOV (-1 if none)."""
        g = self.gaze_deg if gaze_deg is None else gaze_deg
        k = int(round((g - 45.0) / 90.0)) % 4  # nearest area bearing 45 + 90 k
        return k if abs(_angle_diff_deg(45.0 + 90.0 * k, g)) <= FOV_DEG / 2 else -1

    def visible(self, gaze_deg=None):
        """(N_SLOTS,) list of 0.0/1.0: present, centre inside the FOV, not behind an occluder."""
        g = self.gaze_deg if gaze_deg is None else gaze_deg
        m = [0.0] * N_SLOTS
        for s in self.slot_list:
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
        h, w = 0.15, 0.05  # fences: low walls around each area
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
        self.segs, self.cyls, self.aux, self.occluders, self.fence_h = segs, cyls, aux, occluders, w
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


gym.register(id="Playroom-v0", entry_point="envs:PlayroomEnv")


# -- validation cases (Section 6, mu) -------------------------------------------------------------


def validation_set(behavior, stochastic=False, n=8, seed=0, T=40):
    """Held-out trajectories per behaviour for the validation loss L_mu (Section 6).

    The gaze is fixed on the behaviour's quadrant (quadrant 3 for animate behaviours, its mixture
    quadrant otherwise) and each trajectory has the crafted variation of Section 6 (the paper's
    Appendix F is missing; these are our choices): reaching with its three objects at new random
    places; peekaboo with the gaze arriving, leaving and coming back at random times (the only way
    to test a contingent behaviour); static at a new random place (its stochastic variant's start);
    every other behaviour from a new phase (a random number of warm-up steps).
    Returns obs (n, T + 1, OBS_DIM) float32, actions (n, T) int64 (action t leads from obs t to t+1),
    and `quadrant`, the index of the component group I_k that the case scores.
    """
    _check_choice("behaviour", behavior, BEHAVIORS)
    animate = behavior if behavior in ANIMATE else "chasing"
    env = PlayroomEnv("mixture", animate, stochastic or behavior == "static")
    q = 3 if behavior in ANIMATE else ("static", "periodic", "noise").index(behavior)
    rng = np.random.default_rng(seed)
    obs, acts = np.zeros((n, T + 1, OBS_DIM), np.float32), np.zeros((n, T), np.int64)
    for i in range(n):
        aux = env.default_aux.copy()
        if behavior == "reaching":  # new object places, well apart, inside the area
            while True:
                local = rng.uniform(-1.25, 1.25, (N_AUX, 2))
                if min(np.hypot(*(local[a] - local[b])) for a in range(3) for b in range(a)) > 1.2:
                    break
            aux[N_AUX * q:N_AUX * (q + 1)] = np.array(env.areas[q].c) + local
        bearing = env.areas[q].bearing_deg
        start = bearing + 96.0 if behavior == "peekaboo" else bearing
        ob, _ = env.reset(seed=int(rng.integers(2 ** 31)), options={"aux": aux, "gaze_deg": start})
        if behavior != "peekaboo":  # new start state: warm the program up for a random number of steps
            for _ in range(int(rng.integers(0, 40))):
                ob, *_ = env.step(0)
        schedule = np.zeros(T, np.int64)
        if behavior == "peekaboo":  # look back at step t1, away at t2, back at t3
            t1, t2, t3 = sorted(rng.choice(np.arange(2, T - 2), 3, replace=False))
            schedule[[t1, t2, t3]] = [8, 7, 8]  # -96, +96, -96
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
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error("--steps must be >= 1")
    for mode in OBS_MODES:
        env = PlayroomEnv(args.world, args.animate, args.stochastic, obs_mode=mode)
        env.reset(seed=args.seed)
        actions = np.random.default_rng(args.seed).integers(0, 9, args.steps)
        t0 = time.perf_counter()
        for a in actions:
            env.step(int(a))
        dt = time.perf_counter() - t0
        print(f"playroom {args.world}/{args.animate} obs_mode={mode:6s}: {args.steps / dt:9.0f} steps/s (one core)")
    if args.gif_steps > 0:
        env = PlayroomEnv(args.world, args.animate, args.stochastic, render_mode="rgb_array")
        env.reset(seed=args.seed)
        rng = np.random.default_rng(args.seed)
        frames = [env.render()]
        for _ in range(args.gif_steps):
            env.step(int(rng.integers(9)))
            frames.append(env.render())
        path = os.path.join(args.out, f"random_{args.world}_{args.animate}.gif")
        save_gif(frames, path)
        print(f"wrote {path}")


# TEMPORARY during parallel development: VoxelMine lives in voxelmine_wip.py until merged here.
try:
    from voxelmine_wip import *  # noqa: F401,F403
except Exception:  # the helper file may be mid-edit
    pass


if __name__ == "__main__":
    commands = {"playroom": playroom_main, "voxelmine": globals().get("voxelmine_main")}
    if len(sys.argv) < 2 or sys.argv[1] not in commands or sys.argv[1] in ("-h", "--help"):
        print(__doc__.strip())
        print("\nusage: python envs.py {playroom,voxelmine} [--help]")
        sys.exit(0 if len(sys.argv) > 1 and sys.argv[1] in ("-h", "--help") else 2)
    commands[sys.argv[1]](sys.argv[2:])

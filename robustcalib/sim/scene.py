"""Street scenes from a seed: road with lane markings, curbs, sidewalks, facades with windows and doors,
poles, traffic signs, trees, parked and moving cars, and the lighting.

World frame: x along the road (the ego drives towards +x), y to the left, z up, ground at z = 0; metres.
Everything is a triangle mesh (boxes, cylinders, jittered ellipsoids for foliage) with one material id and
one colour tint per triangle. Moving cars are kept apart and placed at the frame's time
(:meth:`Scene.triangles_at`). Same seed -> same scene, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from robustcalib.sim.materials import INDEX


class MeshBuilder:
    """Accumulates triangles ``(T, 3, 3)`` with a material id and an RGB tint each.

    Each part keeps its material and tint as given (one id and one ``(3,)`` float32 tint, or per-triangle arrays
    from :meth:`add_arrays`); :meth:`arrays` expands them once (a street has thousands of parts: per-part
    ``np.full`` / ``np.tile`` cost more than the geometry)."""

    def __init__(self):
        self.tris, self.mats, self.tints = [], [], []

    def add(self, tris, material: str, tint=(1.0, 1.0, 1.0)):
        self.tris.append(np.asarray(tris, np.float32).reshape(-1, 3, 3))
        self.mats.append(INDEX[material])
        self.tints.append(np.asarray(tint, np.float32).reshape(3))

    def add_arrays(self, tris, mats: np.ndarray, tints: np.ndarray):
        """Triangles with their own per-triangle material ids ``(T,)`` and tints ``(T, 3)`` (a placed car)."""
        self.tris.append(np.asarray(tris, np.float32).reshape(-1, 3, 3))
        self.mats.append(np.asarray(mats, np.int32))
        self.tints.append(np.asarray(tints, np.float32))

    def arrays(self):
        if not self.tris:
            return np.zeros((0, 3, 3), np.float32), np.zeros(0, np.int32), np.zeros((0, 3), np.float32)
        counts = [len(t) for t in self.tris]
        whole = {i for i, m in enumerate(self.mats) if isinstance(m, np.ndarray)}  # per-triangle parts
        mats = np.repeat(np.array([0 if isinstance(m, np.ndarray) else m for m in self.mats], np.int32), counts)
        tints = np.repeat(np.stack([np.zeros(3, np.float32) if i in whole else t for i, t in enumerate(self.tints)]),
                          counts, axis=0)
        if whole:
            start = np.cumsum([0] + counts)
            for i in whole:
                mats[start[i]:start[i + 1]] = self.mats[i]
                tints[start[i]:start[i + 1]] = self.tints[i]
        return np.concatenate(self.tris), mats, tints

    # --------------------------------------------------------------------------- primitives
    def box(self, lo, hi, material, tint=(1, 1, 1), yaw=0.0, centre=None, taper=(0.0, 0.0)):
        """Box with corners ``lo``, ``hi`` (m); rotated by ``yaw`` about z through ``centre`` (default its centre)."""
        tris = box_triangles(lo, hi, taper)
        if yaw != 0.0:
            tris = _transform(tris, yaw, centre if centre is not None else (np.asarray(lo) + np.asarray(hi)) / 2)
        self.add(tris, material, tint)

    def cylinder(self, base, radius, height, material, tint=(1, 1, 1), sides=10):
        """Vertical cylinder standing on ``base (x, y, z)``."""
        self.add(cylinder_triangles(base, radius, height, sides), material, tint)

    def blob(self, centre, radii, material, rng, tint=(1, 1, 1), jitter=0.25):
        """Ellipsoid with radially jittered vertices: a cluttered foliage clump."""
        self.add(blob_triangles(centre, radii, rng, jitter), material, tint)


def box_triangles(lo, hi, taper=(0.0, 0.0)) -> np.ndarray:
    """12 triangles of an axis-aligned box, outward winding; ``taper`` (m) moves the top face inwards in x and y
    (a frustum: car cabins with sloped windows).

    Corner ``i`` takes ``hi`` on axis ``k`` where bit ``k`` of ``i`` is set (float32); the top corners get the taper
    added (always, even 0: -0.0 + 0.0 = +0.0) by the float32 scalar ops of the former per-corner
    ``c[i, k] += +-t`` (numpy's promotion: float32 with a Python float, float64 with a numpy one)."""
    lh = np.array([lo, hi], np.float32)
    (l0, l1, l2), (h0, h1, h2) = lh
    t0, t1 = taper
    return np.array([l0, l1, l2, h0, h1, h2, l0 + t0, h0 - t0, l1 + t1, h1 - t1], np.float32)[_BOX_IDX]


def _box_index() -> np.ndarray:
    """``(12, 3, 3)`` positions in ``[lo (3), hi (3), lo_x + t0, hi_x - t0, lo_y + t1, hi_y - t1]`` of every
    triangle vertex coordinate (two triangles per face, quad ``a b c d`` -> ``a b c``, ``a c d``)."""
    corner = np.array([[(i & 1) * 3, 1 + ((i >> 1) & 1) * 3, 2 + ((i >> 2) & 1) * 3] for i in range(8)])
    corner[4:, 0] = [6, 7, 6, 7]  # top corners: tapered x and y
    corner[4:, 1] = [8, 8, 9, 9]
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    return corner[np.array([t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))])]


_BOX_IDX = _box_index()


def cylinder_triangles(base, radius, height, sides=10) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, sides + 1)
    ring = np.stack([np.cos(a), np.sin(a)], 1) * radius
    b = np.asarray(base, np.float32)
    lo = np.column_stack([ring + b[:2], np.full(sides + 1, b[2])])
    hi = lo + [0, 0, height]
    tris = []
    for i in range(sides):
        tris += [[lo[i], lo[i + 1], hi[i + 1]], [lo[i], hi[i + 1], hi[i]], [hi[i], hi[i + 1], b + [0, 0, height]]]
    return np.array(tris, np.float32)


_ICO = None


def _icosphere():
    """Unit icosphere, one subdivision (80 faces)."""
    global _ICO
    if _ICO is None:
        t = (1 + 5 ** 0.5) / 2
        v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
             [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
        f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
             [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
             [6, 2, 10], [8, 6, 7], [9, 8, 1]]
        v = [np.array(p, float) / np.linalg.norm(p) for p in v]
        faces, cache = [], {}

        def mid(i, j):
            key = (min(i, j), max(i, j))
            if key not in cache:
                m = v[i] + v[j]
                v.append(m / np.linalg.norm(m))
                cache[key] = len(v) - 1
            return cache[key]
        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            faces += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        _ICO = (np.array(v), np.array(faces))
    return _ICO


def blob_triangles(centre, radii, rng, jitter=0.25) -> np.ndarray:
    v, f = _icosphere()
    v = v * (1 + jitter * (rng.random(len(v)) - 0.5))[:, None] * np.asarray(radii) + np.asarray(centre)
    return v[f].astype(np.float32)


def _transform(tris, yaw, centre):
    if yaw == 0.0:
        return tris
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)
    ctr = np.asarray(centre, np.float32)
    return (tris - ctr) @ R.T + ctr


# ------------------------------------------------------------------------------------------------ scene
@dataclass
class Mover:
    """A car driving along x: local-frame triangles placed at ``(x0 + speed * t, y)`` with ``heading``."""

    tris: np.ndarray
    mats: np.ndarray
    tints: np.ndarray
    x0: float
    y: float
    heading: float
    speed: float


@dataclass
class Scene:
    """A generated street. ``light``: sun direction (unit, world, towards the sun), intensities, exposure."""

    seed: int
    tris: np.ndarray
    mats: np.ndarray
    tints: np.ndarray
    movers: list
    road: dict
    light: dict
    ego: dict = field(default_factory=dict)

    def triangles_at(self, time: float, static: bool = True):
        """All triangles (static street first, then the moving cars placed at ``time`` s): ``(tris, mats, tints)``.

        ``static=False``: only the moving cars.
        """
        parts = [(self.tris, self.mats, self.tints)] if static else [(self.tris[:0], self.mats[:0], self.tints[:0])]
        for m in self.movers:
            c, s = np.cos(m.heading), np.sin(m.heading)
            R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)
            pos = np.array([m.x0 + m.speed * np.cos(m.heading) * time, m.y, 0.0], np.float32)
            parts.append((m.tris @ R.T + pos, m.mats, m.tints))
        return tuple(np.concatenate(x) for x in zip(*parts))

    def ego_pose(self, time: float, height: float) -> np.ndarray:
        """``world <- LiDAR`` pose (4, 4) of the ego's LiDAR at ``time`` (drives +x in the right lane; with a
        turn route, along :func:`turn_route`, the body pitching and rolling about the point on the ground below
        the LiDAR)."""
        e = self.ego
        T = np.eye(4)
        if "route" in e:
            r = e["route"]
            yaw, pitch, roll = (float(np.interp(time, r["t"], r[k])) for k in ("yaw", "pitch", "roll"))
            T[:3, :3] = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
            T[:3, 3] = [np.interp(time, r["t"], r["x"]), np.interp(time, r["t"], r["y"]), 0.0]
            T[:3, 3] += T[:3, :3] @ np.array([0.0, 0.0, height])
            return T
        yaw = e["yaw_amp"] * np.sin(e["yaw_freq"] * time)
        c, s = np.cos(yaw), np.sin(yaw)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = [e["x0"] + e["speed"] * time, e["y"] + e["y_amp"] * np.sin(e["yaw_freq"] * time), height]
        return T


def _car(rng, colour):
    """A car in its local frame (x forward, centre of the footprint at the origin)."""
    mb = MeshBuilder()
    L, W = rng.uniform(3.9, 4.9), rng.uniform(1.7, 1.95)
    h_body, h_cab = rng.uniform(0.55, 0.8), rng.uniform(0.45, 0.65)
    clearance = 0.3
    mb.box((-L / 2, -W / 2, clearance), (L / 2, W / 2, clearance + h_body), "car_paint", colour)
    cab_l = L * rng.uniform(0.45, 0.6)
    off = rng.uniform(-0.4, 0.0)
    top = clearance + h_body
    slope = (rng.uniform(0.3, 0.6), rng.uniform(0.15, 0.3))  # windscreen and side-window slopes
    mb.box((-cab_l / 2 + off, -W / 2 + 0.08, top), (cab_l / 2 + off, W / 2 - 0.08, top + h_cab), "car_glass",
           taper=slope)
    mb.box((-cab_l / 2 + off + slope[0], -W / 2 + 0.08 + slope[1], top + h_cab - 0.03),
           (cab_l / 2 + off - slope[0], W / 2 - 0.08 - slope[1], top + h_cab + 0.04), "car_paint", colour)  # roof
    for sx in (-1, 1):  # A and C pillars
        x_p = off + sx * (cab_l / 2 - slope[0] / 2)
        for sy in (-1, 1):
            y_p = sy * (W / 2 - 0.08 - slope[1] / 2)
            mb.box((x_p - 0.06, y_p - 0.04, top), (x_p + 0.06, y_p + 0.04, top + h_cab), "car_paint", colour)
    for sx in (-1, 1):
        for sy in (-1, 1):
            mb.box((sx * L * 0.32 - 0.33, sy * W / 2 - 0.12, 0.0), (sx * L * 0.32 + 0.33, sy * W / 2 + 0.02 * sy, 0.62),
                   "tyre")
        mb.box((sx * L / 2 - 0.02, -0.26, clearance + 0.15), (sx * L / 2 + 0.02 * sx, 0.26, clearance + 0.27), "plate")
    return mb.arrays()


def generate_scene(seed: int, length: float = 260.0, route: str = "straight", drive_s: float = 5.0) -> Scene:
    """Build the street of ``seed``: a straight road along x from ``-60`` to ``length`` m (see module doc).

    ``route="turn"``: the same street crossed by a side street at an intersection, where the ego slows down,
    turns left or right by 90 degrees and speeds up again (:func:`turn_route`); ``drive_s`` (s) is how long it
    drives, so that the side street is long enough and no moving car crosses its path. The main street of a
    seed is the same in both routes (its random draws come first and are not changed by the intersection;
    objects inside the crossing are drawn, then left out), so a straight scene is bit-identical to before.
    """
    if route not in ROUTES:
        raise ValueError(f"route must be one of {ROUTES}, got {route!r}")
    rng = np.random.default_rng([int(seed), 0x5C3E])
    mb = MeshBuilder()
    lane_w = rng.uniform(3.0, 3.7)
    n_lanes = int(rng.choice([1, 1, 2]))  # lanes per direction
    carriageway = lane_w * n_lanes           # driving lanes per direction, edge line at |y| = carriageway
    hw = carriageway + rng.uniform(2.1, 2.7)  # plus a parking strip along each curb
    side_w = rng.uniform(2.0, 5.0)
    curb_h = rng.uniform(0.10, 0.18)
    x_lo, x_hi = -80.0, length + 80.0
    ego_speed = rng.uniform(6, 12)
    road = {"half_width": hw, "edge_line": carriageway + 0.1, "lane_width": lane_w, "dash": rng.uniform(2.5, 4.0),
            "gap": rng.uniform(5.0, 9.0)}

    asphalt_tint = rng.uniform(0.7, 1.3) * np.ones(3)
    big = 2000.0
    mb.add([[[-big, -big, 0], [big, -big, 0], [big, big, 0]], [[-big, -big, 0], [big, big, 0], [-big, big, 0]]],
           "asphalt", asphalt_tint)
    ground_kind = str(rng.choice(["grass", "concrete"]))
    ego_y = None
    crossing = None
    if route == "turn":  # the side street's own draws: a separate stream, so the main street's stay as they are
        rng_x = np.random.default_rng([int(seed), 0x7A2])
        side = _side_street_params(rng_x)
        turn = _turn_params(rng_x, ego_speed)
        crossing = {"side": side, "turn": turn}
    _street_sides(mb, rng, hw, side_w, curb_h, ground_kind, x_lo, x_hi, crossing=None if crossing is None else
                  _crossing_gaps(crossing, lane_w, hw, ego_speed))

    # moving cars: oncoming (left lanes, heading -x) and ahead in the ego's direction
    movers = []
    for _ in range(int(rng.integers(3, 9))):
        tris, mats, tints = _car(rng, _car_colour(rng))
        oncoming = rng.random() < 0.6
        lane = int(rng.integers(0, n_lanes))
        y = (lane + 0.5) * lane_w * (1 if oncoming else -1)
        if oncoming:
            speed, x0 = rng.uniform(5, 14), rng.uniform(0, length + 60)
        else:  # ahead of the ego and at least as fast, so it never drives into the ego
            speed, x0 = ego_speed * rng.uniform(1.0, 1.3), rng.uniform(10, 120)
        movers.append(Mover(tris, mats, tints, float(x0), float(y), float(np.pi if oncoming else 0.0), float(speed)))

    sun_az, sun_el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(15, 65))
    light = {
        "sun_dir": np.array([np.cos(sun_el) * np.cos(sun_az), np.cos(sun_el) * np.sin(sun_az), np.sin(sun_el)]),
        "sun": float(rng.uniform(0.6, 1.3)),
        "ambient": float(rng.uniform(0.25, 0.5)),
        "sky_tint": rng.uniform([0.45, 0.6, 0.8], [0.75, 0.8, 0.95]),
        "exposure": float(rng.uniform(0.8, 1.3)),
        "white_balance": rng.uniform(0.93, 1.07, 3),
    }
    ego = {"x0": 0.0, "y": -lane_w / 2 + rng.uniform(-0.2, 0.2), "speed": ego_speed,
           "yaw_amp": rng.uniform(0, 0.02), "yaw_freq": rng.uniform(0.1, 0.4), "y_amp": rng.uniform(0, 0.2)}
    if crossing is not None:
        ego_y = ego["y"]
        gaps = _crossing_gaps(crossing, lane_w, hw, ego_speed)
        ego["route"] = turn_route(ego_speed, ego_y, crossing["turn"], gaps["x_c"], crossing["side"]["lane_w"],
                                  drive_s + 1.0)
        _side_street(mb, rng_x, crossing["side"], gaps["x_c"], side_length=ego_speed * (drive_s + 1.0) + 80.0,
                     main_hw=hw, main_build_line=hw + side_w)
        movers = [m for m in movers if _clear_of_route(m, ego["route"], drive_s + 1.0)]
    tris, mats, tints = mb.arrays()
    return Scene(int(seed), tris, mats, tints, movers, road, light, ego)


#: Ego routes of :func:`generate_scene`.
ROUTES = ("straight", "turn")


def _street_sides(mb, rng, hw, side_w, curb_h, ground_kind, x_lo, x_hi, crossing=None, ground_top=0.02):
    """Curbs, sidewalks, ground, facades, poles, signs, trees and parked cars along both sides of a road on x.

    ``crossing`` (``{"x_c", "road", "build"}``, optional): a side street crosses at ``x = x_c``; curbs, sidewalks
    and parked cars stop within ``road`` m of it and facades within ``build`` m. Objects there are still drawn
    (into a discarded builder), so the random stream, and everything outside the crossing, stays the same.
    """
    scrap = MeshBuilder()

    def target(a, b, reach):  # the builder for an object spanning x in [a, b]
        if crossing is None or b < crossing["x_c"] - reach or a > crossing["x_c"] + reach:
            return mb
        return scrap

    def strip(y0, y1, z0, z1, material, tint=(1, 1, 1)):
        if crossing is None:
            mb.box((x_lo, y0, z0), (x_hi, y1, z1), material, tint)
            return
        for a, b in ((x_lo, crossing["x_c"] - crossing["road"]), (crossing["x_c"] + crossing["road"], x_hi)):
            mb.box((a, y0, z0), (b, y1, z1), material, tint)

    build_line = hw + side_w
    for sgn in (-1, 1):
        y0, y1 = sorted((sgn * hw, sgn * (hw + 0.2)))
        strip(y0, y1, 0, curb_h, "curb")
        y0, y1 = sorted((sgn * (hw + 0.2), sgn * build_line))
        strip(y0, y1, 0, curb_h, "sidewalk", rng.uniform(0.85, 1.15, 3))
        y0, y1 = sorted((sgn * build_line, sgn * (build_line + 40)))
        strip(y0, y1, -0.5, ground_top, ground_kind, rng.uniform(0.8, 1.2, 3))

        # facades
        x = x_lo + rng.uniform(0, 10)
        while x < x_hi:
            w = rng.uniform(8, 30)
            if rng.random() < 0.18:  # a gap between buildings
                x += rng.uniform(4, 15)
                continue
            _building(target(x, x + w, crossing and crossing["build"]), rng, x, x + w, sgn,
                      build_line + rng.uniform(0, 2.5))
            x += w + rng.uniform(0, 1.5)

        # poles, signs, trees, along the sidewalk
        x = x_lo + rng.uniform(0, 8)
        while x < x_hi:
            y_side = sgn * (hw + rng.uniform(0.6, max(0.7, side_w - 0.6)))
            kind = rng.choice(["tree", "tree", "lamp", "sign", "none"], p=[0.3, 0.15, 0.25, 0.2, 0.1])
            into = target(x - 3.0, x + 3.0, crossing and crossing["road"])
            if kind == "tree":
                _tree(into, rng, (x, y_side))
            elif kind == "lamp":
                h = rng.uniform(5, 8)
                into.cylinder((x, y_side, curb_h), rng.uniform(0.07, 0.13), h, "metal_pole")
                arm_y = y_side - sgn * 1.2
                into.box((x - 0.05, min(arm_y, y_side), curb_h + h - 0.1), (x + 0.05, max(arm_y, y_side), curb_h + h),
                         "metal_pole")
                into.box((x - 0.25, arm_y - 0.15, curb_h + h - 0.25), (x + 0.25, arm_y + 0.15, curb_h + h - 0.1),
                         "metal_pole")
            elif kind == "sign":
                h = rng.uniform(2.0, 3.0)
                into.cylinder((x, y_side, curb_h), 0.04, h, "metal_pole", sides=8)
                face = str(rng.choice(["sign_face", "sign_red", "sign_blue"]))
                s = rng.uniform(0.3, 0.45)
                # plates face -x (the oncoming ego) on the right side, +x on the left
                into.box((x - 0.06, y_side - s, curb_h + h - 2 * s), (x - 0.03, y_side + s, curb_h + h + 0.05), face)
                into.box((x - 0.03, y_side - s, curb_h + h - 2 * s), (x, y_side + s, curb_h + h + 0.05), "metal_pole")
            x += rng.uniform(6, 18)

        # parked cars along the curb
        x = x_lo + rng.uniform(0, 10)
        while x < x_hi:
            if rng.random() < 0.55:
                tris, mats, tints = _car(rng, _car_colour(rng))
                yaw = (0 if rng.random() < 0.8 else np.pi) + rng.normal(0, 0.03)
                c, s = np.cos(yaw), np.sin(yaw)
                R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)
                pos = np.array([x, sgn * (hw - 1.2 - rng.uniform(0, 0.2)), 0], np.float32)
                target(x - 2.5, x + 2.5, crossing and crossing["road"] + 3.0).add_arrays(tris @ R.T + pos, mats, tints)
            x += rng.uniform(5.5, 9)


# ------------------------------------------------------------------------------------------------ turns
def _side_street_params(rng) -> dict:
    """The side street's layout (its own random stream): lane width, lanes, half width, sidewalk, curb, ground."""
    lane_w = rng.uniform(2.8, 3.5)
    n_lanes = int(rng.choice([1, 1, 2]))
    hw = lane_w * n_lanes + rng.uniform(0.8, 2.5)
    return {"lane_w": lane_w, "n_lanes": n_lanes, "hw": hw, "side_w": rng.uniform(2.0, 4.5),
            "curb_h": rng.uniform(0.10, 0.18), "ground": str(rng.choice(["grass", "concrete"]))}


def _turn_params(rng, ego_speed: float) -> dict:
    """How the ego turns: direction, radius (m), turn speed (m/s), braking and acceleration (m/s^2), when the
    arc starts (s), and the body's pitch and roll per m/s^2 of longitudinal and lateral acceleration (rad)."""
    left = bool(rng.random() < 0.5)
    return {"left": left, "radius": float(rng.uniform(9.0, 14.0) if left else rng.uniform(6.0, 10.0)),
            "v_turn": float(min(ego_speed, rng.uniform(3.5, 6.0))), "brake": float(rng.uniform(1.5, 3.0)),
            "accel": float(rng.uniform(1.0, 2.5)), "t_turn": float(rng.uniform(0.8, 2.0)),
            "pitch_per_ms2": float(np.radians(rng.uniform(0.3, 0.6))),
            "roll_per_ms2": float(np.radians(rng.uniform(0.3, 0.6))),
            "bump_amp": float(np.radians(rng.uniform(0.05, 0.25))), "bump_freq": float(rng.uniform(0.8, 2.0)),
            "bump_phase": rng.uniform(0, 2 * np.pi, 2)}


def _speed_profile(ego_speed, turn, t):
    """Speed (m/s) at times ``t``: braking to the turn speed so as to reach it at ``t_turn``, constant through the
    arc, then accelerating back to ``ego_speed``."""
    arc_s = turn["radius"] * np.pi / 2 / turn["v_turn"]
    before = turn["v_turn"] + turn["brake"] * np.clip(turn["t_turn"] - t, 0, None)
    after = turn["v_turn"] + turn["accel"] * np.clip(t - turn["t_turn"] - arc_s, 0, None)
    return np.minimum(ego_speed, np.where(t < turn["t_turn"], before, after))


def _crossing_gaps(crossing, lane_w, hw, ego_speed) -> dict:
    """Where the side street crosses (``x_c``) and how far the main street's objects keep from it."""
    side, turn = crossing["side"], crossing["turn"]
    t = np.arange(0.0, turn["t_turn"], 1e-3)
    s_turn = float(np.sum(_speed_profile(ego_speed, turn, t)) * 1e-3)  # distance driven before the arc
    # the arc ends in the side street's right lane: x_c -+ lane_w / 2 for a right / left turn
    x_c = s_turn + turn["radius"] + (side["lane_w"] / 2 if turn["left"] else -side["lane_w"] / 2)
    return {"x_c": x_c, "road": side["hw"] + 0.2, "build": side["hw"] + side["side_w"] + 1.0}


def turn_route(ego_speed, ego_y, turn, x_c, side_lane_w, duration, step=0.005) -> dict:
    """The ego's path through a 90-degree turn, sampled every ``step`` s over ``duration`` s.

    Returns ``{"t", "x", "y", "yaw", "pitch", "roll"}`` arrays (s, m, rad): straight along +x at ``y = ego_y``,
    an arc of ``turn["radius"]`` into the side street, then straight along +-y. Pitch follows the longitudinal
    acceleration (nose down when braking), roll the lateral one (outwards in the turn), plus small road bumps.
    """
    t = np.arange(0.0, duration + step, step)
    v = _speed_profile(ego_speed, turn, t)
    s = np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 * step)])
    R, sgn = turn["radius"], (1.0 if turn["left"] else -1.0)
    x_s = x_c + sgn * side_lane_w / 2 - R  # where the arc starts
    s_arc = R * np.pi / 2
    u = np.clip(s - x_s, 0, s_arc) / R     # angle turned so far
    past = np.clip(s - x_s - s_arc, 0, None)
    before = s < x_s
    x = np.where(before, s, x_s + R * np.sin(u))
    y = np.where(before, ego_y, ego_y + sgn * R * (1 - np.cos(u)) + sgn * past)
    yaw = sgn * u
    a_long = np.gradient(v, step)
    a_lat = np.where((s >= x_s) & (s <= x_s + s_arc), sgn * v ** 2 / R, 0.0)
    ph = turn["bump_phase"]
    bumps = turn["bump_amp"] * np.sin(2 * np.pi * turn["bump_freq"] * t[:, None] + ph)
    return {"t": t, "x": x, "y": y, "yaw": yaw,
            "pitch": -turn["pitch_per_ms2"] * a_long + bumps[:, 0],
            "roll": turn["roll_per_ms2"] * a_lat + bumps[:, 1]}


def _side_street(mb, rng, side, x_c, side_length, main_hw, main_build_line):
    """The side street along y through ``x = x_c``, built like the main street in its own frame (x' along it)
    and turned by 90 degrees; it stops its curbs and objects where it crosses the main street."""
    local = MeshBuilder()
    crossing = {"x_c": 0.0, "road": main_hw + 0.2, "build": main_build_line + 1.0}
    _street_sides(local, rng, side["hw"], side["side_w"], side["curb_h"], side["ground"], -side_length,
                  side_length, crossing=crossing, ground_top=0.015)  # below the main street's ground: no z-fight
    tris, mats, tints = local.arrays()
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], np.float32)  # x' -> +y, y' -> -x
    mb.add_arrays(tris @ R.T + np.array([x_c, 0, 0], np.float32), mats, tints)


def _clear_of_route(mover, route, duration, clearance=5.0) -> bool:
    """True when the moving car keeps ``clearance`` m from the ego over the drive (left turns cross its lane)."""
    t = np.linspace(0.0, duration, 200)
    ex, ey = (np.interp(t, route["t"], route[k]) for k in ("x", "y"))
    mx = mover.x0 + mover.speed * np.cos(mover.heading) * t
    return bool(np.min(np.hypot(mx - ex, mover.y - ey)) > clearance)


def _car_colour(rng):
    palette = np.array([[0.9, 0.9, 0.9], [0.1, 0.1, 0.1], [0.5, 0.5, 0.52], [0.7, 0.1, 0.1], [0.1, 0.2, 0.55],
                        [0.95, 0.8, 0.1], [0.2, 0.4, 0.2], [0.75, 0.75, 0.8]])
    return palette[rng.integers(len(palette))] / 0.5 * rng.uniform(0.85, 1.1)


def _building(mb, rng, x0, x1, sgn, y_front):
    height = rng.uniform(5, 24)
    depth = rng.uniform(8, 15)
    y0, y1 = sorted((sgn * y_front, sgn * (y_front + depth)))
    wall = str(rng.choice(["plaster", "brick", "concrete", "dark_panel"], p=[0.4, 0.3, 0.2, 0.1]))
    tint = rng.uniform(0.7, 1.3, 3) if wall == "plaster" else rng.uniform(0.9, 1.1, 3)
    mb.box((x0, y0, 0), (x1, y1, height), wall, tint)
    face_y = sgn * y_front  # the facade plane facing the road
    out = -sgn * 0.06       # windows stick out slightly towards the road
    floor_h = rng.uniform(2.8, 3.6)
    win_w, win_h = rng.uniform(0.8, 1.6), rng.uniform(1.0, 1.8)
    spacing = win_w + rng.uniform(0.8, 2.5)
    n_floors = int((height - 1.0) // floor_h)
    xs = np.arange(x0 + spacing / 2 + 0.5, x1 - win_w, spacing)
    for f in range(n_floors):
        z = f * floor_h + (floor_h - win_h) / 2 + (0.3 if f == 0 else 0.0)
        for xw in xs:
            if f == 0 and rng.random() < 0.2:
                # a door
                ya, yb = sorted((face_y, face_y + 2 * out))
                mb.box((xw, ya, 0), (xw + min(win_w, 1.2), yb, 2.2), "wood_door", rng.uniform(0.7, 1.3, 3))
                continue
            ya, yb = sorted((face_y, face_y + out))
            mb.box((xw - 0.08, ya, z - 0.08), (xw + win_w + 0.08, yb, z + win_h + 0.08), "window_frame")
            ya, yb = sorted((face_y + out, face_y + 1.4 * out))
            mb.box((xw, ya, z), (xw + win_w, yb, z + win_h), "glass", rng.uniform(0.8, 1.3, 3))
    if rng.random() < 0.35 and x1 - x0 > 6:  # a bright poster / shop banner: vivid colour, low reflectivity
        px = rng.uniform(x0 + 0.5, x1 - 4)
        ya, yb = sorted((face_y + 1.5 * out, face_y + 2 * out))
        colour = rng.uniform(0.3, 1.2, 3)
        mb.box((px, ya, 2.4), (px + rng.uniform(2, 4), yb, 3.0 + rng.uniform(0, 0.6)), "poster", colour)


def _tree(mb, rng, xy):
    h = rng.uniform(2.0, 4.0)
    mb.cylinder((xy[0], xy[1], 0.1), rng.uniform(0.1, 0.22), h + 0.5, "bark", sides=8)
    crown_r = rng.uniform(1.2, 2.8)
    tint = rng.uniform([0.7, 0.8, 0.6], [1.3, 1.3, 1.2])
    for _ in range(int(rng.integers(5, 12))):
        c = np.array([xy[0], xy[1], h + crown_r]) + rng.normal(0, 1, 3) * [crown_r * 0.6, crown_r * 0.6, crown_r * 0.5]
        r = crown_r * rng.uniform(0.35, 0.7) * rng.uniform(0.8, 1.2, 3)
        mb.blob(c, r, "foliage", rng, tint * rng.uniform(0.85, 1.15))

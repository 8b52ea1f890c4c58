""":class:`SimulatedSource`: simulated frames through the same :class:`~robustcalib.data.frame.FrameSource`
interface as the real loaders, generated on the fly and deterministic in ``(seed, index)``.

Frames come in sequences: frame ``i`` belongs to scene ``i // frames_per_scene`` (a new street every
``frames_per_scene`` frames, so a long training set does not repeat one street) and is taken
``(i % frames_per_scene) * dt`` seconds after the ego started driving down it; ``Frame.ego_pose`` is the
world <- LiDAR pose of that scene's world frame. Construction is cheap; scenes are built lazily and the
last few are cached per process, so the source can be handed to DataLoader workers (the Embree scenes are
never pickled).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np

from robustcalib.data.deskew import point_times
from robustcalib.data.frame import Camera, Frame
from robustcalib.errors import fail
from robustcalib.geometry.transforms import invert_np
from robustcalib.sim.camera import camera_rays, render_image
from robustcalib.sim.lidar import scan
from robustcalib.sim.raycast import LayeredCaster, RayCaster
from robustcalib.sim.rigs import load_rig, random_rig
from robustcalib.sim.scene import ROUTES, generate_scene


def render_frame(scene, rig, time: float, rng: np.random.Generator, name: str = "sim", cache: dict | None = None,
                 shadows: bool = True, sweep_s: float = 0.0) -> Frame:
    """Render every camera of ``rig`` and one LiDAR sweep of ``scene`` at ``time`` (s) -> :class:`Frame`.

    ``sweep_s`` > 0: the LiDAR takes that long per revolution while the ego drives on, and the camera fires when
    it faces forward (at ``time``, mid-sweep, as KITTI's trigger does); the points are not motion-compensated
    (:func:`~robustcalib.sim.lidar.scan`). ``Frame.ego_pose`` is the pose at ``time``.

    ``Frame.extras``: ``"ring"`` (N,) int16 ring per point (0 = top beam), ``"depth"`` camera name ->
    (H, W) float32 ray-cast depth (m, inf = sky), ``"scene_seed"``, ``"time"``.
    """
    cache = {} if cache is None else cache
    _, mats, tints = scene.triangles_at(time)
    if cache.get("static_seed") != scene.seed:  # the street's BVH is built once per scene
        cache["static"], cache["static_seed"] = RayCaster(scene.tris), scene.seed
    moving = RayCaster(scene.triangles_at(time, static=False)[0], groups=[len(m.tris) for m in scene.movers])
    caster = LayeredCaster([cache["static"], moving])
    world_T_lidar = scene.ego_pose(time, rig.lidar.mount_height) @ rig.lidar.mount()
    if "lidar_dirs" not in cache:
        cache["lidar_dirs"] = rig.lidar.directions()
    poses = world_T_lidar
    if sweep_s > 0:  # each azimuth step's firing time: the convention deskew undoes (one home, point_times)
        steps = len(cache["lidar_dirs"][0]) // rig.lidar.n_rings
        taus = time + point_times(cache["lidar_dirs"][0][:steps], sweep_s)  # ring 0's columns, in scan order
        poses = np.stack([scene.ego_pose(tau, rig.lidar.mount_height) @ rig.lidar.mount() for tau in taus])
    sweep = scan(caster, scene, (mats, tints), rig.lidar, poses, rng, cache["lidar_dirs"])
    images, depths = {}, {}
    for cam_name, cam in rig.cameras.items():
        key = ("rays", cam_name)
        if key not in cache:
            cache[key] = camera_rays(cam)
        world_T_cam = world_T_lidar @ invert_np(cam.T_cam_lidar)
        out = render_image(caster, scene, (mats, tints), cam, world_T_cam, rng, cache[key], shadows)
        images[cam_name], depths[cam_name] = out["image"], out["depth"]
    return Frame(sweep["points"], images, dict(rig.cameras), name=name, ego_pose=world_T_lidar,
                 extras={"ring": sweep["ring"], "depth": depths, "scene_seed": scene.seed, "time": time})


class SimulatedSource:
    """Simulated frames, generated on demand.

    Args:
        seed: base seed; frame ``i`` depends only on ``(seed, i)`` and the options below.
        n_frames: number of frames.
        rig: ``"kitti"`` (default), ``"nuscenes"``, a ``rig.yaml`` path, a :class:`~robustcalib.sim.rigs.Rig`, or
            ``"random"``: a new rig per scene (:func:`~robustcalib.sim.rigs.random_rig`, one camera ``"cam"``;
            every frame of a scene shares it, so sequences keep one extrinsic), drawn from ``(seed, scene)``.
        rig_ranges: overrides of :data:`~robustcalib.sim.rigs.RANDOM_RIG_RANGES` (``rig="random"`` only).
        cache_dir: optional folder of rendered frames (``.npz``, no pickles), keyed by every option above, so
            that parallel trainings and later runs render each frame once; written atomically.
        render_scale: camera resolution factor (e.g. 0.34 for training at ~128 x 416); K is scaled to match.
        frames_per_scene: frames per street before a new one starts.
        dt: seconds between consecutive frames (10 Hz like KITTI).
        shadows: cast shadow rays (costs ~20 % of the render time).
        lidar_sweep_s: seconds per LiDAR revolution during which the ego moves on (0.1 for a 10 Hz Velodyne;
            0, the default: an instantaneous sweep); the points are then not motion-compensated, like KITTI raw's.
        route: ``"straight"`` (default: down one street, gently weaving) or ``"turn"``: each street has an
            intersection where the ego brakes, turns 90 degrees left or right and speeds up again, its body
            pitching and rolling with the accelerations (:func:`~robustcalib.sim.scene.turn_route`): drives that
            excite rotation about several axes, for motion-based (hand-eye) calibration.

    >>> src = SimulatedSource(seed=3, n_frames=2, render_scale=0.1)
    >>> len(src), src.camera_names
    (2, ['cam_front'])
    """

    def __init__(self, seed: int = 0, n_frames: int = 100, rig="kitti", render_scale: float = 1.0,
                 frames_per_scene: int = 50, dt: float = 0.1, shadows: bool = True, rig_ranges: dict | None = None,
                 cache_dir=None, lidar_sweep_s: float = 0.0, route: str = "straight"):
        if n_frames < 1 or frames_per_scene < 1:
            raise fail("SimulatedSource", f"n_frames and frames_per_scene must be >= 1, got {n_frames}, {frames_per_scene}")
        if not 0 < render_scale <= 4:
            raise fail("SimulatedSource", f"render_scale must be in (0, 4], got {render_scale}")
        self.seed, self.n_frames, self.frames_per_scene, self.dt = int(seed), int(n_frames), int(frames_per_scene), dt
        self.render_scale, self.shadows = float(render_scale), bool(shadows)
        if not 0 <= lidar_sweep_s <= 1:
            raise fail("SimulatedSource", f"lidar_sweep_s must be in [0, 1] seconds, got {lidar_sweep_s}")
        self.lidar_sweep_s = float(lidar_sweep_s)
        if route not in ROUTES:
            raise fail("SimulatedSource", f"route must be one of {', '.join(ROUTES)}, got {route!r}")
        self.route = route
        self.random_rig = isinstance(rig, str) and rig == "random"
        self.rig_ranges = dict(rig_ranges or {})
        if rig_ranges and not self.random_rig:
            raise fail("SimulatedSource", "rig_ranges only applies to rig='random'")
        self.rig = self.rig_of_scene(0) if self.random_rig else load_rig(rig).scaled(self.render_scale)
        self.camera_names = self.rig.camera_names
        self._scenes, self._caches = OrderedDict(), OrderedDict()
        self.cache_dir = None
        if cache_dir is not None:
            key = json.dumps([self.seed, str(rig), self.rig_ranges, self.render_scale, self.frames_per_scene, self.dt,
                              self.shadows] + ([self.lidar_sweep_s] if self.lidar_sweep_s else [])
                             + ([self.route] if self.route != "straight" else []), sort_keys=True)
            self.cache_dir = Path(cache_dir).expanduser() / hashlib.sha1(key.encode()).hexdigest()[:16]

    def rig_of_scene(self, scene_index: int):
        """The rig that sees scene ``scene_index`` (the fixed one unless ``rig="random"``)."""
        if not self.random_rig:
            return self.rig
        return random_rig(np.random.default_rng([self.seed, scene_index, 0xA1]), self.rig_ranges).scaled(self.render_scale)

    @property
    def cameras(self) -> dict:
        """The cameras of the fixed rig (with ``rig="random"``: of scene 0 only; each frame carries its own)."""
        return dict(self.rig.cameras)

    def __len__(self) -> int:
        return self.n_frames

    def __getstate__(self):  # DataLoader workers: ship the recipe, not the caches
        state = dict(self.__dict__)
        state["_scenes"], state["_caches"] = OrderedDict(), OrderedDict()
        return state

    def scene(self, scene_index: int):
        if scene_index not in self._scenes:
            length = self.frames_per_scene * self.dt * 16.0 + 140.0  # covers the drive at the top ego speed
            seed = int(np.random.default_rng([self.seed, scene_index]).integers(2**31))
            self._scenes[scene_index] = generate_scene(seed, length, self.route, self.frames_per_scene * self.dt)
            self._caches[scene_index] = {}  # rays and BVH of this scene's rig and street
            while len(self._scenes) > 2:
                self._scenes.popitem(last=False)
                self._caches.popitem(last=False)
        return self._scenes[scene_index]

    def __getitem__(self, index: int) -> Frame:
        if not -self.n_frames <= index < self.n_frames:
            raise IndexError(f"frame {index} out of range for {self.n_frames} simulated frames")
        index %= self.n_frames
        scene_index, step = divmod(index, self.frames_per_scene)
        rng = np.random.default_rng([self.seed, index, 0x51])
        path = None if self.cache_dir is None else self.cache_dir / f"{index:06d}.npz"
        if path is not None and path.is_file():
            return _read_frame(path)
        with one_blas_thread():
            scene = self.scene(scene_index)
            frame = render_frame(scene, self.rig_of_scene(scene_index), step * self.dt, rng,
                                 name=f"sim/seed{self.seed}/{index:06d}", cache=self._caches[scene_index],
                                 shadows=self.shadows, sweep_s=self.lidar_sweep_s)
        if path is not None:
            _write_frame(path, frame)
        return frame


_BLAS = None


def one_blas_thread():
    """Context: numpy's BLAS on one thread while a frame renders. Its matmuls here are ``(N, 3) @ (3, 3)``:
    with its default two threads on a shared 2-core CPU, OpenBLAS' spinning workers took the core from Embree
    and from each other (a frame's LiDAR ``d @ R.T`` 2.6 ms -> 83 ms, its ray casting 49 -> 137 ms; measured by
    ``benchmarks/bench_sim.py``). Each row of a matmul is computed alike on any thread count: same bits."""
    global _BLAS
    if _BLAS is None:
        from threadpoolctl import ThreadpoolController

        _BLAS = ThreadpoolController()  # finds the loaded libraries once; limit() is then cheap
    return _BLAS.limit(limits=1, user_api="blas")


def _write_frame(path: Path, frame: Frame) -> None:
    """A rendered frame -> ``.npz`` (points, ring, each camera's image and calibration, ego pose)."""
    arrays = {"points": frame.points, "ring": frame.extras["ring"], "ego_pose": frame.ego_pose,
              "name": np.array(frame.name), "time": np.array(frame.extras["time"]),
              "scene_seed": np.array(frame.extras["scene_seed"]), "cameras": np.array(list(frame.cameras))}
    for n, c in frame.cameras.items():
        arrays.update({f"image/{n}": frame.images[n], f"K/{n}": c.K, f"T/{n}": c.T_cam_lidar,
                       f"dist/{n}": c.distortion, f"size/{n}": np.array([c.width, c.height]),
                       f"model/{n}": np.array(c.model), f"xi/{n}": np.array(c.xi)})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)  # atomic: a parallel reader sees the whole file or none


def _read_frame(path: Path) -> Frame:
    """The inverse of :func:`_write_frame` (the ray-cast depth maps are not kept)."""
    try:
        z = np.load(path, allow_pickle=False)
        cams = {str(n): Camera(str(n), *z[f"size/{n}"].tolist(), z[f"K/{n}"], z[f"T/{n}"], z[f"dist/{n}"],
                               **({"model": str(z[f"model/{n}"]), "xi": float(z[f"xi/{n}"])} if f"model/{n}" in z
                                  else {}))
                for n in z["cameras"]}
        return Frame(z["points"], {n: z[f"image/{n}"] for n in cams}, cams, name=str(z["name"]),
                     ego_pose=z["ego_pose"], extras={"ring": z["ring"], "time": float(z["time"]),
                                                     "scene_seed": int(z["scene_seed"])})
    except (OSError, KeyError, ValueError) as exc:
        raise fail(path, f"unreadable simulator cache file ({exc}); delete it to render the frame again") from None

"""The **motion** coarse stage: the extrinsic from the two sensors' own motions (hand-eye calibration), no guess needed.

Along a drive the camera and the LiDAR are one rigid body, so their motions between two frames ``i``, ``j`` are
the same motion seen in two frames: with ``X = T_cam_lidar``, the camera's motion ``A = inv(W_i) W_j`` (pose of
camera ``j`` in camera ``i``) and the LiDAR's ``B = inv(P_i) P_j`` satisfy ``A X = X B`` (Tsai & Lenz's
``AX = XB``). Per pair, in rotation and translation::

    R_A R_X = R_X R_B,            R_A t_X + s * u_A = R_X t_B + t_X

**The camera's motion** comes from its images alone (monocular visual odometry, OpenCV): SIFT features, Lowe's
ratio test, the essential matrix with RANSAC on undistorted points, ``recoverPose``. That gives ``R_A`` and the
direction ``u_A`` of the translation, not its length: each pair's scale ``s`` is one more unknown. **The LiDAR's
motion** ``B`` is the data's ``ego_pose`` or LiDAR odometry (KISS-ICP, :class:`~robustcalib.data.odometry.EgoMotion`).

**Why not ``cv2.calibrateHandEye`` alone.** It needs metric camera translations (monocular odometry has none)
and rotation axes that are not all parallel; a car rotates almost only about the vertical, so its rotation-only
step is degenerate about that axis. Here every pair's equations are solved together (``scipy.optimize.
least_squares`` with a soft-L1 loss, over the 6 axes of the correction and one scale per pair). Translation
directions then pin the rotation about the vertical (a straight stretch maps the LiDAR's forward direction onto the
camera's), and turns pin the horizontal lever arm through ``(R_A - I) t_X``.

**No basin.** The fit starts from a closed-form rotation (:func:`align_rotation`: Wahba's problem on the pairs'
directions of travel and turn axes, ``Rotation.align_vectors``), not from the guess, so a guess 30 deg off (or more)
is as good a start as one 1 deg off; the rotation is fitted first with the camera centre held at the guess's (the
lever arm is weakly seen, and left free it drags the rotation's sigma up with it), then the translation is freed.

**What a drive excites.** The per-axis 1-sigma comes from the Gauss-Newton covariance of the fit, ``(J^T J)^-1``
scaled by the residuals' variance, its 6x6 block for the correction (the scales marginalised). On a planar drive
the translation along the rotation axis (the camera's height above the LiDAR, about ``ty``) is not seen: its sigma
is large, so it is reported as not observable and kept at ``T_init``, and the other axes are refitted with it held.
A straight drive leaves the lever arm unseen and the roll about the direction of travel (about ``rz`` for a
forward camera). An axis is observable when its sigma is under :data:`OBSERVABLE_SIGMA`, the joint refinement's
basin (:data:`~robustcalib.methods.joint.MAX_CORRECTION`) divided by 2.

Conventions: ``T_cam_lidar`` maps LiDAR to camera; the correction ``x = (tx, ty, tz, rx, ry, rz)`` acts on the
left, in the camera frame, ``T = pose_to_matrix(x) @ T_init`` (docs/conventions.md); sigma in (cm, deg).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from robustcalib.data.odometry import EgoMotion
from robustcalib.errors import fail
from robustcalib.geometry.transforms import invert_np, matrix_to_pose_np, pose_to_matrix_np
from robustcalib.methods.coarse.base import AXES, CoarseEstimate

#: Pairs of frames used: the LiDAR moved at least ``PAIR_MIN_M`` and at most ``PAIR_MAX_M`` metres between them
#: (a shorter baseline makes the essential matrix ill-conditioned, a longer one loses the image overlap), and
#: each frame pairs with the next ``PAIR_NEXT`` frames that qualify.
PAIR_MIN_M, PAIR_MAX_M, PAIR_NEXT = 0.5, 4.0, 3
#: Fewest camera motions for a solution (each gives 3 rotation and 2 direction equations).
MIN_PAIRS = 4
#: Fewest RANSAC inliers of the essential matrix for a camera motion to be used.
MIN_INLIERS = 40
#: Largest 1-sigma (cm, deg) for an axis to count as observable: half the joint refinement's basin.
OBSERVABLE_SIGMA = np.array([7.5] * 3 + [0.75] * 3)
#: Prior 1-sigma of the guess, per axis of the correction (m, rad): the rough-guess range (+-50 cm, +-30 deg). It
#: keeps a lever arm that the drive does not excite from blurring the rotation, which the drive does excite.
PRIOR_SIGMA = np.array([0.5] * 3 + [np.radians(30.0)] * 3)
#: Residual units of the fit: rotation in rad, translation in m (for one pair: ~1 mrad and ~1 cm).
_ROT_UNIT, _T_UNIT = 1e-3, 1e-2


def image_features(image: np.ndarray, sift=None, max_features: int = 3000):
    """SIFT keypoints and descriptors of an ``(H, W, 3)`` uint8 RGB (or grey) image: ``(points (N, 2), desc (N, 128))``.

    SIFT (OpenCV) rather than ORB: its sub-pixel keypoints gave the more accurate motions on simulated drives."""
    import cv2

    sift = sift or cv2.SIFT_create(nfeatures=max_features)
    grey = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    kp, desc = sift.detectAndCompute(grey, None)
    return np.float64([k.pt for k in kp]).reshape(-1, 2), desc


def undistort_pixels(pixels: np.ndarray, camera) -> np.ndarray:
    """``(N, 2)`` pixels of ``camera`` (a :class:`~robustcalib.data.frame.Camera`) -> the pixels an ideal pinhole
    with the same ``K`` would see, through the camera's own model (OpenCV: ``undistortPoints`` for the pinhole's
    radial-tangential distortion, ``fisheye.undistortPoints`` for the fisheye). Mei cameras are refused (one line):
    their points beyond 90 deg have no pinhole image."""
    import cv2

    p = np.asarray(pixels, np.float64).reshape(-1, 1, 2)
    if camera.model == "fisheye":
        return cv2.fisheye.undistortPoints(p, camera.K, camera.params.reshape(4, 1), P=camera.K).reshape(-1, 2)
    if camera.model != "pinhole":
        raise fail(f"camera {camera.name}: motion coarse stage", f"camera model '{camera.model}' is not supported "
                                                                  "(pinhole and fisheye are)")
    dist = camera.distortion if len(camera.distortion) else None
    return cv2.undistortPoints(p, camera.K, dist, P=camera.K).reshape(-1, 2)


def camera_motion(features_i, features_j, camera) -> dict | None:
    """Monocular relative motion of ``camera`` between two images, from their :func:`image_features`.

    Returns ``{"R": (3, 3), "u": (3,), "inliers": int}`` -- the pose of camera ``j`` in camera ``i``:
    ``X_i = R @ X_j + s * u`` for a point ``X``, ``u`` a unit vector, ``s >= 0`` unknown -- or ``None`` when too few
    features agree (:data:`MIN_INLIERS`). Matches: Lowe's ratio test (0.75); the essential matrix: MAGSAC++
    (``cv2.USAC_MAGSAC``, 1 px) on undistorted pixels, chosen over plain RANSAC, LMedS and USAC_ACCURATE on one
    simulated tuning drive (seed 1, against the exact relative poses), where RANSAC more often picked a wrong
    decomposition (few points in front of both cameras).
    """
    import cv2

    (p1, d1), (p2, d2) = features_i, features_j
    if d1 is None or d2 is None or len(p1) < MIN_INLIERS or len(p2) < MIN_INLIERS:
        return None
    matches = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [m[0] for m in matches if len(m) == 2 and m[0].distance < 0.75 * m[1].distance]
    if len(good) < MIN_INLIERS:
        return None
    K = camera.K
    u1 = undistort_pixels(p1[[m.queryIdx for m in good]], camera)
    u2 = undistort_pixels(p2[[m.trainIdx for m in good]], camera)
    E, mask = cv2.findEssentialMat(u1, u2, K, method=cv2.USAC_MAGSAC, prob=0.999, threshold=1.0)
    if E is None or E.shape[0] < 3 or mask is None or int(mask.sum()) < MIN_INLIERS:
        return None
    n_in, R21, t21, _ = cv2.recoverPose(E[:3], u1, u2, K, mask=mask.copy())
    if n_in < MIN_INLIERS:
        return None
    # recoverPose: X_2 = R21 X_1 + t21, so the pose of camera j (2) in camera i (1) is its inverse
    u = -R21.T @ t21.ravel()
    return {"R": R21.T, "u": u / np.linalg.norm(u), "inliers": int(n_in)}


#: Per-process cache of what :func:`run` computed for a frame (keyed by its name and a sample of its pixels): the
#: image features, the camera motion of a pair, the drive's ego poses. ``calibrate`` reruns the coarse stage on
#: subsets of one drive (without each held-back fold), which then costs a solve, not a second odometry.
_CACHE = {"feat": {}, "motion": {}, "pose": {}}
#: Entries kept per kind: a frame's features are ~1.5 MB, a motion or a pose a few hundred bytes.
_CACHE_SIZE = {"feat": 128, "motion": 20000, "pose": 20000}


def _frame_key(frame, camera: str) -> tuple:
    img = frame.images[camera]
    return (frame.name, camera, img.shape, hash(np.ascontiguousarray(img[::29, ::31]).tobytes()))


def _remember(kind: str, items: dict) -> None:
    cache = _CACHE[kind]
    cache.update(items)
    while len(cache) > _CACHE_SIZE[kind]:
        cache.pop(next(iter(cache)))


def _cached_motion(frames, keys, i, j, camera, cam):
    pair = (keys[i], keys[j])
    if pair not in _CACHE["motion"]:
        for k in (i, j):
            if keys[k] not in _CACHE["feat"]:
                _remember("feat", {keys[k]: image_features(frames[k].images[camera])})
        _remember("motion", {pair: camera_motion(_CACHE["feat"][keys[i]], _CACHE["feat"][keys[j]], cam)})
    return _CACHE["motion"][pair]


def select_pairs(poses: np.ndarray) -> list[tuple[int, int]]:
    """Frame pairs ``(i, j)``, ``i < j``, whose LiDAR baseline is within ``[PAIR_MIN_M, PAIR_MAX_M]``; each ``i``
    with its next :data:`PAIR_NEXT` such ``j``. ``poses (F, 4, 4)`` world <- LiDAR.

    >>> P = np.stack([np.eye(4)] * 6); P[:, 0, 3] = [0, 0.3, 0.9, 1.5, 2.1, 9.0]
    >>> select_pairs(P)
    [(0, 2), (0, 3), (0, 4), (1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4)]
    """
    pairs = []
    for i in range(len(poses)):
        found = 0
        for j in range(i + 1, len(poses)):
            d = float(np.linalg.norm(poses[j][:3, 3] - poses[i][:3, 3]))
            if PAIR_MIN_M <= d <= PAIR_MAX_M:
                pairs.append((i, j))
                found += 1
                if found == PAIR_NEXT:
                    break
    return pairs


#: Rotation axes of pairs that turned less than this (deg) carry no direction: weight ``(turn / AXIS_TURN_DEG)^2``,
#: at most 1, in :func:`align_rotation` (VO's rotation is good to ~0.05 deg, so a 5 deg turn's axis to ~1 deg).
AXIS_TURN_DEG = 5.0
#: Weight of each of the guess's three axes in :func:`align_rotation` against 1 per pair's direction of travel.
GUESS_WEIGHT = 1e-3
#: :func:`align_rotation` is iteratively reweighted (Cauchy weights ``1 / (1 + (r / (ALIGN_CAUCHY * s))^2)`` of each
#: correspondence's angle ``r``, ``s`` the residuals' robust spread, 1.4826 x median, at least
#: ``ALIGN_SCALE_MIN_DEG``), :data:`ALIGN_ITERATIONS` times: on the simulated tuning drives 11-19 % of the pairs'
#: directions of travel were off by more than 5 deg (up to 160 deg), and a plain weighted Wahba fit followed them.
ALIGN_ITERATIONS, ALIGN_CAUCHY, ALIGN_SCALE_MIN_DEG = 5, 2.0, 0.5


def align_rotation(cam_motions: Sequence[dict], lidar_motions: Sequence[np.ndarray],
                   R_guess: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """The LiDAR -> camera rotation that best maps the LiDAR's motions onto the camera's, from no guess at all:
    ``(R (3, 3), rms deg)``.

    Each pair gives two vector correspondences, ``R_X`` taking the LiDAR-frame vector to the camera-frame one: the
    direction of travel (``t_B / |t_B|`` to ``u_A``; the lever arm's share ``(R_A - I) t_X`` is small against a
    baseline of metres) and, for a pair that turned, the rotation axis (``rotvec(R_B)`` to ``rotvec(R_A)``, weighted
    by :data:`AXIS_TURN_DEG`). Their weighted least-squares rotation is Wahba's problem, solved in closed form by
    ``scipy.spatial.transform.Rotation.align_vectors`` (Kabsch/SVD): no basin, whatever the start; it is reweighted
    (:data:`ALIGN_ITERATIONS`) so that pairs whose visual odometry failed do not pull it. A straight drive
    leaves the roll about its direction of travel free (one direction only); a planar drive with a turn pins all three
    angles. ``R_guess (3, 3)``: the guess's rotation, added as three weak correspondences (weight
    :data:`GUESS_WEIGHT` each) so that an angle the drive leaves free stays at the guess instead of an arbitrary one.

    >>> R = Rotation.from_euler("xyz", [70, -20, 100], degrees=True).as_matrix()
    >>> B = [pose_to_matrix_np([1.0 + k, 0.2 * k, 0.0, 0.0, 0.0, 0.1 * k]) for k in range(4)]
    >>> A = [{"R": R @ b[:3, :3] @ R.T, "u": R @ b[:3, 3] / np.linalg.norm(b[:3, 3])} for b in B]
    >>> bool(np.allclose(align_rotation(A, B)[0], R, atol=1e-9))
    True
    """
    a, b, w = [], [], []
    for m, B in zip(cam_motions, lidar_motions):
        tB = B[:3, 3]
        if np.linalg.norm(tB) > 0:
            a.append(m["u"]), b.append(tB / np.linalg.norm(tB)), w.append(1.0)
        ra, rb = Rotation.from_matrix(m["R"]).as_rotvec(), Rotation.from_matrix(B[:3, :3]).as_rotvec()
        turn = np.degrees(np.linalg.norm(rb))
        if turn > 1e-3 and np.linalg.norm(ra) > 1e-9:
            a.append(ra / np.linalg.norm(ra)), b.append(rb / np.linalg.norm(rb))
            w.append(min(1.0, (turn / AXIS_TURN_DEG) ** 2))
    n = len(w)
    if R_guess is not None:
        for k in range(3):
            a.append(np.asarray(R_guess)[:, k]), b.append(np.eye(3)[k]), w.append(GUESS_WEIGHT)
    a, b, w = np.array(a), np.array(b), np.array(w)
    robust = np.ones(len(w))
    for _ in range(ALIGN_ITERATIONS + 1):  # iteratively reweighted: a pair whose direction VO got wrong fades out
        rot, _ = Rotation.align_vectors(a, b, weights=w * robust)
        res = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a[:n], rot.apply(b[:n])), -1, 1)))
        scale = max(1.4826 * float(np.median(res)), ALIGN_SCALE_MIN_DEG)
        robust[:n] = 1.0 / (1.0 + (res / (ALIGN_CAUCHY * scale)) ** 2)
    return rot.as_matrix(), float(np.sqrt(np.average(res ** 2, weights=w[:n] * robust[:n])))


#: Soft-L1 scale of the hand-eye fit, in units of the residuals' robust spread.
_F_SCALE = 3.0
#: The reported 1-sigma is this times the fit's Gauss-Newton one: pairs share frames (each frame is in up to
#: 2 x PAIR_NEXT pairs) and visual odometry's errors are not independent, so the fit's own sigma is too small.
#: Chosen on the simulated tuning drives 500-515 (80 frames at 10 Hz, +-50 cm with +-10 or +-30 deg;
#: ``benchmarks/motion_sigma.py``): the rotation errors were up to 7.5 times the fit's sigma, and 3 is the smallest
#: whole factor whose 2-sigma covers at least 90 % of them (46 of 48 axes); of the axes still observable once
#: scaled, 2-sigma covers 41 of 43 rotation and 6 of 6 translation axes.
SIGMA_SCALE = 3.0


def residual_variance(r: np.ndarray, n_params: int, f_scale: float = _F_SCALE) -> float:
    """Variance factor of a soft-L1 fit's residuals ``r``, for its Gauss-Newton covariance (Huber's M-estimator
    formula): ``sum(psi(r)^2) / (n - n_params) / mean(psi'(r))^2`` with ``psi(r) = r / sqrt(1 + (r / f_scale)^2)``.

    Why not the mean square: the fit's Jacobian (``least_squares``'s) is the loss-weighted one, in which a failed
    visual-odometry pair (a residual 100 times the others) hardly counts; the plain mean square let a few such pairs
    inflate every sigma, and the motion stage then declared well-seen angles unobservable.

    >>> r = np.r_[np.ones(98), 100.0, -100.0]
    >>> round(residual_variance(r, 0), 2), round(float(np.mean(r ** 2)), 1)
    (1.52, 201.0)
    """
    r = np.asarray(r, np.float64)
    z = 1.0 + (r / f_scale) ** 2
    psi, dpsi = r / np.sqrt(z), z ** -1.5
    return float(np.sum(psi ** 2) / max(len(r) - n_params, 1) / max(np.mean(dpsi), 1e-12) ** 2)


def solve_hand_eye(cam_motions: Sequence[dict], lidar_motions: Sequence[np.ndarray], T_init: np.ndarray,
                   hold: np.ndarray | None = None, x0: np.ndarray | None = None) -> dict:
    """Solve ``A X = X B`` for ``X = pose_to_matrix(x) @ T_init`` from camera motions ``{"R", "u"}`` (direction only)
    and LiDAR motions ``(4, 4)``, one scale per pair (each pair's best scale for the current ``x``, in closed form:
    variable projection, so that the fit has 6 unknowns, not 6 + pairs).

    ``hold (6,) bool``: axes of ``x`` kept at 0 (at ``T_init``); ``x0 (6,)``: the fit's start (default 0, ``T_init``;
    :func:`run` starts at :func:`align_rotation`'s answer). Returns ``{"x": (6,) correction in (m, rad),
    "sigma": (6,) 1-sigma in (cm, deg) (``inf`` for a held axis; :data:`SIGMA_SCALE` times the fit's own),
    "T": (4, 4), "scales": (P,), "rms": {"rotation_deg", "translation_m"}}`` (the residuals' robust spreads).

    >>> rng = np.random.default_rng(0)
    >>> X = pose_to_matrix_np([0.3, -0.1, 0.2, 0.05, -0.03, 0.02]) @ np.diag([1, -1, -1, 1.0])
    >>> B = [pose_to_matrix_np(np.r_[rng.normal(0, 2, 3), rng.normal(0, 0.3, 3)]) for _ in range(8)]
    >>> A = [X @ b @ invert_np(X) for b in B]
    >>> cam = [{"R": a[:3, :3], "u": a[:3, 3] / np.linalg.norm(a[:3, 3])} for a in A]
    >>> out = solve_hand_eye(cam, B, np.diag([1, -1, -1, 1.0]))
    >>> bool(np.allclose(out["T"], X, atol=1e-6))
    True
    """
    hold = np.zeros(6, bool) if hold is None else np.asarray(hold, bool)
    free = ~hold
    RA = np.stack([c["R"] for c in cam_motions])
    uA = np.stack([c["u"] for c in cam_motions])
    RB = np.stack([b[:3, :3] for b in lidar_motions])
    tB = np.stack([b[:3, 3] for b in lidar_motions])
    n = len(RA)

    def parts(p):
        x = np.zeros(6)
        x[free] = p
        X = pose_to_matrix_np(x) @ T_init
        RX, tX = X[:3, :3], X[:3, 3]
        # rotation: R_A R_X against R_X R_B, as a rotation vector (rad)
        D = np.einsum("nij,jk->nik", RA, RX) @ np.swapaxes(np.einsum("ij,njk->nik", RX, RB), 1, 2)
        c = np.einsum("nij,j->ni", RA, tX) - tB @ RX.T - tX  # + s * u_A should vanish
        s = np.clip(-np.einsum("ni,ni->n", c, uA), 0, None)    # each pair's best scale (variable projection)
        return Rotation.from_matrix(D).as_rotvec(), c + s[:, None] * uA, s

    prior = PRIOR_SIGMA[free]
    # bounds at 3 prior sigma: the soft-L1 loss also softens the prior's pull, so a lever arm the drive barely sees
    # could otherwise run off to metres
    bounds = (-3 * prior, 3 * prior)

    def residuals(p, units):
        r_rot, r_t, _ = parts(p)
        return np.concatenate([r_rot.ravel() / units[0], r_t.ravel() / units[1], p / prior])

    units = (_ROT_UNIT, _T_UNIT)
    p = np.zeros(int(free.sum())) if x0 is None else np.asarray(x0, np.float64)[free].copy()
    n_data = 6 * n
    for _ in range(3):  # passes 2 and 3 weigh rotation and translation by their own robust spread (MAD)
        sol = least_squares(residuals, np.clip(p, *bounds), loss="soft_l1", f_scale=_F_SCALE, x_scale="jac",
                            args=(units,), bounds=bounds)
        r_rot, r_t, _ = parts(sol.x)
        units = (max(1.4826 * np.median(np.abs(r_rot)), 1e-7), max(1.4826 * np.median(np.abs(r_t)), 1e-7))
        p = sol.x
    sol = least_squares(residuals, np.clip(p, *bounds), loss="soft_l1", f_scale=_F_SCALE, x_scale="jac",
                        args=(units,), bounds=bounds)
    x = np.zeros(6)
    x[free] = sol.x
    Jd, rd = sol.jac[:n_data], sol.fun[:n_data]
    var = residual_variance(rd, len(sol.x), _F_SCALE)
    # posterior covariance: the data's Gauss-Newton information plus the guess's prior (PRIOR_SIGMA); an axis the
    # drive does not excite keeps about its prior sigma and so is reported as not observable
    cov = np.linalg.inv(Jd.T @ Jd / var + np.diag(1.0 / prior ** 2))
    sigma = np.full(6, np.inf)
    sigma[free] = SIGMA_SCALE * np.sqrt(np.clip(np.diag(cov), 0, None))
    sigma_units = sigma * np.r_[[100.0] * 3, [np.degrees(1.0)] * 3]
    return {"x": x, "sigma": sigma_units, "T": pose_to_matrix_np(x) @ T_init, "scales": parts(sol.x)[2],
            "rms": {"rotation_deg": float(np.degrees(units[0])), "translation_m": float(units[1])}}


def run(frames: Sequence, camera: str, T_init: np.ndarray, ctx=None, poses: np.ndarray | None = None) -> CoarseEstimate:
    """The motion coarse stage for ``camera`` over ``frames`` (a drive, in time order). See the module doc.

    ``poses (F, 4, 4)``: the frames' world <- LiDAR poses when the caller has them already; else the frames'
    ``ego_pose``, else LiDAR odometry. Raises a one-line :class:`~robustcalib.errors.RobustCalibError` when the
    drive gives fewer than :data:`MIN_PAIRS` usable camera motions.
    """
    frames = [f for f in frames if camera in f.images]
    where = f"camera {camera}: motion coarse stage"
    if len(frames) < 2:
        raise fail(where, f"needs a drive: {len(frames)} frame(s) with this camera")
    keys = [_frame_key(f, camera) for f in frames]
    if poses is None:
        if all(k in _CACHE["pose"] for k in keys):  # the whole drive's odometry, from an earlier call
            poses, source = [_CACHE["pose"][k][0] for k in keys], _CACHE["pose"][keys[0]][1]
        else:
            ego = EgoMotion()
            poses = [ego.pose(f) for f in frames]
            if any(p is None for p in poses):
                raise fail(where, "the frames have neither ego poses nor times (LiDAR odometry follows a drive)")
            source = ego.source
            _remember("pose", dict(zip(keys, [(p, source) for p in poses])))
    else:
        source = "given"
    poses = np.asarray(poses, np.float64)
    cam = frames[0].cameras[camera]
    undistort_pixels(np.zeros((1, 2)), cam)  # an unsupported camera model fails here, before any image is read
    pairs = select_pairs(poses)
    cam_motions, lidar_motions, used = [], [], []
    for i, j in pairs:
        m = _cached_motion(frames, keys, i, j, camera, cam)
        if m is None:
            continue
        cam_motions.append(m)
        lidar_motions.append(invert_np(poses[i]) @ poses[j])
        used.append((i, j))
    if len(cam_motions) < MIN_PAIRS:
        raise fail(where, f"{len(cam_motions)} usable camera motions (needs {MIN_PAIRS}): the drive must move "
                          f"{PAIR_MIN_M}-{PAIR_MAX_M} m between frames, with texture the camera can track")
    T_init = np.asarray(T_init, np.float64)
    # start at the closed-form rotation (no basin), the camera centre held at the guess's
    R0, align_rms = align_rotation(cam_motions, lidar_motions, T_init[:3, :3])
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = R0, R0 @ T_init[:3, :3].T @ T_init[:3, 3]
    x0 = matrix_to_pose_np(T0 @ invert_np(T_init))
    # rotation first, the camera centre held: the lever arm is weakly seen and, left free, drags the rotation's
    # sigma up with it; then the translation freed, and what the drive does not show held and the rest refitted
    held_t = np.r_[[True] * 3, [False] * 3]
    sol = solve_hand_eye(cam_motions, lidar_motions, T_init, hold=held_t, x0=x0)
    observable = sol["sigma"] <= OBSERVABLE_SIGMA
    if observable[3:].any() and not observable[3:].all():  # hold the rotation angles the drive does not show
        sol = solve_hand_eye(cam_motions, lidar_motions, T_init, hold=~observable, x0=sol["x"] * observable)
        observable &= sol["sigma"] <= OBSERVABLE_SIGMA
    if observable[3:].any():
        full = solve_hand_eye(cam_motions, lidar_motions, T_init, hold=np.r_[[False] * 3, ~observable[3:]],
                              x0=sol["x"])
        obs_full = full["sigma"] <= OBSERVABLE_SIGMA
        if obs_full[:3].any():
            obs_full[3:] &= observable[3:]
            if not obs_full.all():
                full = solve_hand_eye(cam_motions, lidar_motions, T_init, hold=~obs_full, x0=full["x"] * obs_full)
                obs_full &= full["sigma"] <= OBSERVABLE_SIGMA
            if obs_full[3:].all() or obs_full[3:].sum() >= observable[3:].sum():
                sol, observable = full, obs_full
    if not observable.any():
        sol = {**sol, "x": np.zeros(6), "T": T_init.copy()}
    turn = np.degrees([Rotation.from_matrix(b[:3, :3]).magnitude() for b in lidar_motions])
    details = {"pairs": len(used), "ego_motion": str(source),
               "inliers_median": int(np.median([m["inliers"] for m in cam_motions])),
               "pair_turn_deg_max": float(turn.max()), "rms": sol["rms"], "align_rms_deg": align_rms,
               "align_correction_deg": np.degrees(x0[3:]).tolist(),
               "correction": {a: float(v * (100.0 if k < 3 else np.degrees(1.0))) for k, (a, v) in
                              enumerate(zip(AXES, sol["x"]))}}
    return CoarseEstimate(T=sol["T"], stage="motion", sigma=sol["sigma"], observable=observable, details=details)

"""Data association for robot localization (Olson et al., RSS 2005, section V-C).

A map of corner features and a scan that re-observes some of them. A corner
has a position, an orientation (the direction of its bisector, pointing into
free space) and a type (a 90° or a 270° corner), so one correspondence
(scan corner, map corner) of the same type fully specifies the rigid
transform from the scan frame to the map frame. Every type-compatible
correspondence is a hypothesis; two hypotheses are consistent when their
implied transforms agree. SCGP picks the largest mutually consistent set,
and the ratio of the second to the first eigenvalue says whether the
answer is ambiguous.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from scgp_robust._validation import check_int, check_threshold, make_rng

__all__ = [
    "CORNER_90",
    "CORNER_270",
    "CornerSet",
    "CornerProblem",
    "DataAssociation",
    "MatchScores",
    "paper_corner_problem",
    "random_corner_problem",
    "transform_corners",
    "corner_hypotheses",
    "hypothesis_transforms",
    "corner_affinity",
    "associate_corners",
    "match_scores",
    "leading_eigenvectors",
]

#: Corner types.
CORNER_90, CORNER_270 = 0, 1


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _rot(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.cos(theta), np.sin(theta)


@dataclass(frozen=True)
class CornerSet:
    """Corner features in one frame.

    Attributes
    ----------
    positions : ndarray of shape (K, 2)
    orientations : ndarray of shape (K,)
        Bisector direction in radians.
    types : ndarray of shape (K,), int
        :data:`CORNER_90` or :data:`CORNER_270`.
    labels : tuple of str
        A name per corner (used in plots and hypothesis labels).
    """

    positions: np.ndarray
    orientations: np.ndarray
    types: np.ndarray
    labels: tuple[str, ...]

    def __post_init__(self) -> None:
        p = np.asarray(self.positions, dtype=np.float64)
        o = np.asarray(self.orientations, dtype=np.float64)
        t = np.asarray(self.types, dtype=np.int64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"positions must have shape (K, 2), got {p.shape}.")
        if o.shape != (p.shape[0],) or t.shape != (p.shape[0],):
            raise ValueError(
                f"orientations and types must have shape ({p.shape[0]},), "
                f"got {o.shape} and {t.shape}."
            )
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(o))):
            raise ValueError("corner positions and orientations must be finite.")
        labels = tuple(self.labels) if self.labels else tuple(str(k) for k in range(p.shape[0]))
        if len(labels) != p.shape[0]:
            raise ValueError(f"labels must name all {p.shape[0]} corners, got {len(labels)}.")
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "orientations", o)
        object.__setattr__(self, "types", t)
        object.__setattr__(self, "labels", labels)

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    def subset(self, keep: np.ndarray) -> CornerSet:
        """Corners selected by an index or boolean array."""
        keep = np.asarray(keep)
        idx = np.flatnonzero(keep) if keep.dtype == bool else keep
        return CornerSet(
            self.positions[idx],
            self.orientations[idx],
            self.types[idx],
            tuple(self.labels[i] for i in idx),
        )


def transform_corners(corners: CornerSet, pose: Sequence[float]) -> CornerSet:
    """Apply the rigid transform ``pose = (theta, tx, ty)`` to corners.

    Returns
    -------
    CornerSet
    """
    theta, tx, ty = (float(v) for v in pose)
    c, s = np.cos(theta), np.sin(theta)
    p = corners.positions
    q = np.column_stack([c * p[:, 0] - s * p[:, 1] + tx, s * p[:, 0] + c * p[:, 1] + ty])
    return CornerSet(q, _wrap(corners.orientations + theta), corners.types.copy(), corners.labels)


@dataclass(frozen=True)
class CornerProblem:
    """A localization problem: a corner map and a scan of it.

    Attributes
    ----------
    map : CornerSet
        Corners in the map frame.
    scan : CornerSet
        Corners in the robot frame.
    true_matches : ndarray of shape (M, 2), int
        Correct (scan index, map index) pairs.
    true_pose : ndarray of shape (3,)
        ``(theta, tx, ty)`` taking scan coordinates to map coordinates.
    """

    map: CornerSet
    scan: CornerSet
    true_matches: np.ndarray
    true_pose: np.ndarray


def paper_corner_problem(remove_corner: int | str | None = None) -> CornerProblem:
    """The data-association example of the paper's Fig. 7.

    Map corners ``a``–``j``; scan corners ``1``–``4``. Corners 1 and 4 are
    270° corners and can match ``c``, ``d`` or ``g``; corners 2 and 3 are
    90° corners and can match ``a``, ``b``, ``e``, ``f``, ``h``, ``i`` or
    ``j``: 20 hypotheses. The scan is a rectangular recess in a wall; the
    correct association is d1/e2/f3/g4. The geometry reproduces the two
    partial matches the paper describes: ``a``, ``b``, ``c`` form the same
    shape as corners 2, 3, 4 (a2/b3/c4), and ``g``, ``h``, ``i`` the same
    shape as corners 1, 2, 3 (g1/h2/i3); ``j`` is a distractor. With exact
    transform agreement these give the paper's twelve consistent pairs.
    The exact coordinates are not in the paper; these are a reconstruction.

    Parameters
    ----------
    remove_corner : int or str, optional
        A scan corner to delete (``4`` gives the paper's ambiguous case: the
        robot could be in the middle, d1/e2/f3, or on the right, g1/h2/i3).

    Returns
    -------
    CornerProblem
    """
    deg = np.pi / 180.0
    # Scan (robot frame): a 3 m wide, 2 m deep recess seen from above.
    scan = CornerSet(
        positions=np.array([[0.0, 0.0], [0.0, -2.0], [3.0, -2.0], [3.0, 0.0]]),
        orientations=np.array([45.0, 45.0, 135.0, 135.0]) * deg,
        types=np.array([CORNER_270, CORNER_90, CORNER_90, CORNER_270]),
        labels=("1", "2", "3", "4"),
    )
    true_pose = np.array([90.0 * deg, 9.0, 1.0])
    d, e, f, g = (transform_corners(scan, true_pose).subset(np.array([k])) for k in range(4))
    # g, h, i: the shape of 1, 2, 3 with 1 on g (shared with the true match g4).
    theta_ghi = true_pose[0] + scan.orientations[3] - scan.orientations[0]
    pose_ghi = np.array([theta_ghi, *g.positions[0]])
    ghi = transform_corners(scan, pose_ghi)
    # a, b, c: the shape of 2, 3, 4, in the upper left of the map.
    pose_abc = np.array([0.0, -1.0, 7.0])
    abc = transform_corners(scan, pose_abc)
    j = CornerSet(np.array([[2.0, -3.0]]), np.array([-60.0 * deg]), np.array([CORNER_90]), ("j",))
    parts = [
        abc.subset(np.array([1])),
        abc.subset(np.array([2])),
        abc.subset(np.array([3])),
        d,
        e,
        f,
        g,
        ghi.subset(np.array([1])),
        ghi.subset(np.array([2])),
        j,
    ]
    cmap = CornerSet(
        np.vstack([p.positions for p in parts]),
        np.concatenate([p.orientations for p in parts]),
        np.concatenate([p.types for p in parts]),
        tuple("abcdefghij"),
    )
    true = np.array([[0, 3], [1, 4], [2, 5], [3, 6]])
    if remove_corner is not None:
        label = str(remove_corner)
        if label not in scan.labels:
            raise ValueError(f"remove_corner must be one of {scan.labels}, got {remove_corner!r}.")
        k = scan.labels.index(label)
        keep = np.array([i for i in range(len(scan)) if i != k])
        scan = scan.subset(keep)
        true = true[true[:, 0] != k]
        true[:, 0] = np.searchsorted(keep, true[:, 0])
    return CornerProblem(map=cmap, scan=scan, true_matches=true, true_pose=true_pose)


def random_corner_problem(
    seed: int | None = 0,
    *,
    n_map: int = 40,
    extent: float = 40.0,
    sensor_range: float = 12.0,
    position_sigma: float = 0.05,
    angle_sigma_deg: float = 2.0,
    n_spurious: int = 3,
    miss_prob: float = 0.1,
    min_visible: int = 4,
) -> CornerProblem:
    """A random corner map and a noisy scan with missed and spurious corners.

    Parameters
    ----------
    seed : int or None
        Seed of the private random generator.
    n_map : int
        Number of map corners, uniform in a square of side ``extent``.
    extent : float
        Side of the map square in metres.
    sensor_range : float
        The robot sees the map corners within this distance.
    position_sigma, angle_sigma_deg : float
        Noise of the observed corner positions (m) and orientations (degrees).
    n_spurious : int
        Corners detected in the scan that are not in the map.
    miss_prob : float
        Probability that a visible corner is not detected.
    min_visible : int
        The robot pose is redrawn until at least this many corners are detected.

    Returns
    -------
    CornerProblem
    """
    n_map = check_int(n_map, "n_map", minimum=2)
    n_spurious = check_int(n_spurious, "n_spurious", minimum=0)
    rng = make_rng(seed)
    cmap = CornerSet(
        rng.uniform(-extent / 2, extent / 2, size=(n_map, 2)),
        rng.uniform(-np.pi, np.pi, size=n_map),
        rng.integers(0, 2, size=n_map),
        tuple(f"m{k}" for k in range(n_map)),
    )
    for _ in range(1000):
        pose = np.array(
            [rng.uniform(-np.pi, np.pi), *rng.uniform(-extent / 4, extent / 4, size=2)]
        )
        dist = np.hypot(*(cmap.positions - pose[1:]).T)
        seen = np.flatnonzero((dist <= sensor_range) & (rng.random(n_map) >= miss_prob))
        if seen.size >= min_visible:
            break
    else:  # pragma: no cover - only with absurd parameters
        raise ValueError("could not place the robot where enough corners are visible.")
    # Map -> robot frame is the inverse of the scan -> map pose.
    c, s = np.cos(pose[0]), np.sin(pose[0])
    q = cmap.positions[seen] - pose[1:]
    local = np.column_stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1]])
    local += rng.normal(0.0, position_sigma, size=local.shape)
    ori = cmap.orientations[seen] - pose[0] + rng.normal(0, np.deg2rad(angle_sigma_deg), seen.size)
    rad = sensor_range * np.sqrt(rng.random(n_spurious))
    ang = rng.uniform(-np.pi, np.pi, n_spurious)
    spur = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    pos = np.vstack([local, spur])
    ori = np.concatenate([ori, rng.uniform(-np.pi, np.pi, n_spurious)])
    typ = np.concatenate([cmap.types[seen], rng.integers(0, 2, n_spurious)])
    order = rng.permutation(pos.shape[0])
    names = tuple(str(k + 1) for k in range(pos.shape[0]))
    scan = CornerSet(pos[order], _wrap(ori[order]), typ[order], names)
    inv = np.argsort(order)
    true = np.column_stack([inv[: seen.size], seen])
    true = true[np.argsort(true[:, 0])]
    return CornerProblem(map=cmap, scan=scan, true_matches=true, true_pose=pose)


def corner_hypotheses(scan: CornerSet, cmap: CornerSet) -> np.ndarray:
    """All type-compatible (scan index, map index) pairs, scan-major.

    Returns
    -------
    ndarray of shape (H, 2), int
        Ordered by scan corner, then map corner (the order of the paper's Fig. 8).
    """
    same = scan.types[:, None] == cmap.types[None, :]
    return np.argwhere(same).astype(np.int64)


def hypothesis_transforms(scan: CornerSet, cmap: CornerSet, hypotheses: np.ndarray) -> np.ndarray:
    """The rigid transform implied by each correspondence.

    Returns
    -------
    ndarray of shape (H, 3)
        ``(theta, tx, ty)`` with ``R(theta) s + t = m`` and ``theta`` taking
        the scan corner's orientation to the map corner's.
    """
    h = np.asarray(hypotheses, dtype=np.int64).reshape(-1, 2)
    theta = _wrap(cmap.orientations[h[:, 1]] - scan.orientations[h[:, 0]])
    c, s = _rot(theta)
    ps = scan.positions[h[:, 0]]
    pm = cmap.positions[h[:, 1]]
    t = pm - np.column_stack([c * ps[:, 0] - s * ps[:, 1], s * ps[:, 0] + c * ps[:, 1]])
    return np.column_stack([theta, t])


def _apply(theta: np.ndarray, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply transforms (broadcast over leading axes) to points ``p`` (..., 2)."""
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    x, y = p[..., :1], p[..., 1:]
    return np.concatenate([c * x - s * y, s * x + c * y], axis=-1) + t


def _support(
    scan: CornerSet,
    cmap: CornerSet,
    hyps: np.ndarray,
    tf: np.ndarray,
    pairs: np.ndarray,
    position_tol: float,
    angle_tol: float,
    chunk: int = 4096,
) -> np.ndarray:
    """Scan corners, besides the pair's own two, explained by each pair's transform."""
    out = np.zeros(pairs.shape[0])
    for lo in range(0, pairs.shape[0], chunk):
        pr = pairs[lo : lo + chunk]
        a, b = tf[pr[:, 0]], tf[pr[:, 1]]
        # Mean rotation, and the translation that maps the mean of the two scan
        # corners onto the mean of the two map corners.
        theta = np.arctan2(np.sin(a[:, 0]) + np.sin(b[:, 0]), np.cos(a[:, 0]) + np.cos(b[:, 0]))
        ps = 0.5 * (scan.positions[hyps[pr[:, 0], 0]] + scan.positions[hyps[pr[:, 1], 0]])
        pm = 0.5 * (cmap.positions[hyps[pr[:, 0], 1]] + cmap.positions[hyps[pr[:, 1], 1]])
        t = pm - _apply(theta, np.zeros(2), ps)
        q = _apply(theta[:, None], t[:, None, :], scan.positions[None, :, :])  # (P, S, 2)
        qo = scan.orientations[None, :] + theta[:, None]  # (P, S)
        dpos = np.linalg.norm(q[:, :, None, :] - cmap.positions[None, None, :, :], axis=-1)
        dang = np.abs(_wrap(qo[:, :, None] - cmap.orientations[None, None, :]))
        ok = (
            (dpos <= position_tol)
            & (dang <= angle_tol)
            & (scan.types[None, :, None] == cmap.types[None, None, :])
        )
        explained = ok.any(axis=2)  # (P, S)
        rows = np.arange(pr.shape[0])
        explained[rows, hyps[pr[:, 0], 0]] = False
        explained[rows, hyps[pr[:, 1], 0]] = False
        out[lo : lo + chunk] = explained.sum(axis=1)
    return out


def corner_affinity(
    scan: CornerSet,
    cmap: CornerSet,
    hypotheses: np.ndarray | None = None,
    *,
    kernel: str = "gaussian",
    position_tol: float = 0.3,
    angle_tol: float = np.deg2rad(10.0),
    support_weighting: bool = True,
) -> np.ndarray:
    """Pairwise consistency of correspondence hypotheses.

    For hypotheses *i* and *j* with transforms ``T_i`` and ``T_j`` the
    difference of the transforms is measured where it matters, on the
    corners themselves: ``e_ij = max(|T_i(s_j) - m_j|, |T_j(s_i) - m_i|)``
    in position and ``|θ_i - θ_j|`` in angle, normalized by the tolerances
    into one residual ``z`` (the position tolerance grows by half the angle
    tolerance times the distance between the two scan corners, the effect of
    a rotation error). This is independent of where the scan and map frames
    have their origins. Hypotheses sharing a scan corner or a map
    corner exclude each other and get 0.

    Parameters
    ----------
    scan, cmap : CornerSet
        Scan and map corners.
    hypotheses : ndarray of shape (H, 2), optional
        (scan index, map index) pairs; by default :func:`corner_hypotheses`.
    kernel : {"gaussian", "boolean"}
        ``"boolean"``: 1 when ``z <= 1`` (the paper's "identical transforms").
        ``"gaussian"``: ``exp(-2 z²)``, i.e. a standard deviation of half the
        tolerance.
    position_tol : float
        Position tolerance in metres.
    angle_tol : float
        Angle tolerance in radians.
    support_weighting : bool
        Multiply each pair's affinity by the fraction of the *other* scan
        corners that the pair's transform puts onto a map corner of the same
        type (within the tolerances). Two hypotheses always explain their own
        two corners, so what tells a full match from a partial one is the
        rest of the scan. This removes the chance-level agreement of wrong
        pairs (the paper's "DC offset", section IV-D) and separates the
        correct pose from partial matches: in the paper's example the
        eigenvalue ratio drops from 2/3 (plain boolean test) to 1/3. Ignored
        when the scan has at most two corners.

    Returns
    -------
    ndarray of shape (H, H)
        Symmetric float64 affinity with a zero diagonal.
    """
    if kernel not in ("gaussian", "boolean"):
        raise ValueError(f"kernel must be 'gaussian' or 'boolean', got {kernel!r}.")
    position_tol = check_threshold(position_tol, "position_tol")
    angle_tol = check_threshold(angle_tol, "angle_tol")
    hyps = corner_hypotheses(scan, cmap) if hypotheses is None else np.asarray(hypotheses, np.int64)
    if hyps.ndim != 2 or hyps.shape[1] != 2:
        raise ValueError(f"hypotheses must have shape (H, 2), got {hyps.shape}.")
    tf = hypothesis_transforms(scan, cmap, hyps)
    ps, pm = scan.positions[hyps[:, 0]], cmap.positions[hyps[:, 1]]
    # T_i applied to scan corner of j, compared with map corner of j: (H, H).
    ij = np.linalg.norm(_apply(tf[:, None, 0], tf[:, None, 1:], ps[None, :, :]) - pm[None], axis=-1)
    e_pos = np.maximum(ij, ij.T)
    e_ang = np.abs(_wrap(tf[:, None, 0] - tf[None, :, 0]))
    # A rotation error of up to half the angle tolerance moves the other
    # corner by that much times the lever arm between the two scan corners.
    lever = np.linalg.norm(ps[:, None, :] - ps[None, :, :], axis=-1)
    z = np.hypot(e_pos / (position_tol + 0.5 * angle_tol * lever), e_ang / angle_tol)
    if kernel == "boolean":
        A = (z <= 1.0).astype(np.float64)
    else:
        A = np.exp(-2.0 * z**2)
    exclusive = (hyps[:, None, 0] == hyps[None, :, 0]) | (hyps[:, None, 1] == hyps[None, :, 1])
    A[exclusive] = 0.0
    A[A < 1e-9] = 0.0
    n_scan = len(scan)
    if support_weighting and n_scan > 2:
        iu = np.argwhere(np.triu(A > 0, k=1))
        if iu.size:
            w = _support(scan, cmap, hyps, tf, iu, 2.0 * position_tol, 2.0 * angle_tol)
            A[iu[:, 0], iu[:, 1]] *= w / (n_scan - 2)
            A[iu[:, 1], iu[:, 0]] = A[iu[:, 0], iu[:, 1]]
    np.fill_diagonal(A, 0.0)
    return A


@dataclass(frozen=True)
class DataAssociation:
    """Result of :func:`associate_corners`.

    Attributes
    ----------
    hypotheses : ndarray of shape (H, 2), int
        All (scan index, map index) hypotheses.
    labels : tuple of str
        A label per hypothesis, map corner then scan corner (``"d1"``).
    affinity : ndarray of shape (H, H)
    indicator : ndarray of shape (H,)
        SCGP's continuous indicator (unit norm, oriented positive).
    mask : ndarray of shape (H,), bool
        Hypotheses selected by SCGP.
    matches : ndarray of shape (M, 2), int
        Selected (scan index, map index) pairs, made one-to-one by keeping
        the higher-scoring hypothesis of any conflict.
    ambiguity : float
        ``|λ₂| / |λ₁|``; near 1 means two equally good explanations.
    eigenvalue : float
        Dominant eigenvalue of the affinity.
    score : float
        Average consensus of the selected set.
    pose : ndarray of shape (3,) or None
        ``(theta, tx, ty)`` fitted to the matches (scan to map); None without matches.
    """

    hypotheses: np.ndarray
    labels: tuple[str, ...]
    affinity: np.ndarray = field(repr=False)
    indicator: np.ndarray
    mask: np.ndarray
    matches: np.ndarray
    ambiguity: float
    eigenvalue: float
    score: float
    pose: np.ndarray | None

    @property
    def matched_labels(self) -> list[str]:
        """Labels of the matches (e.g. ``['d1', 'e2', 'f3', 'g4']``)."""
        lab = dict(zip(map(tuple, self.hypotheses.tolist()), self.labels, strict=True))
        return [lab[tuple(m)] for m in self.matches.tolist()]


def _fit_pose(scan: CornerSet, cmap: CornerSet, matches: np.ndarray) -> np.ndarray | None:
    if matches.shape[0] == 0:
        return None
    ps, pm = scan.positions[matches[:, 0]], cmap.positions[matches[:, 1]]
    if matches.shape[0] == 1:
        return hypothesis_transforms(scan, cmap, matches)[0]
    # 2-D Procrustes: the rotation that best aligns the centred point sets.
    cs, cm = ps.mean(axis=0), pm.mean(axis=0)
    a, b = ps - cs, pm - cm
    theta = np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))
    t = cm - _apply(np.asarray(theta), np.zeros(2), cs)
    return np.array([theta, *t])


def associate_corners(
    scan: CornerSet | CornerProblem,
    cmap: CornerSet | None = None,
    *,
    kernel: str = "gaussian",
    position_tol: float = 0.3,
    angle_tol: float = np.deg2rad(10.0),
    support_weighting: bool = True,
) -> DataAssociation:
    """Associate scan corners with map corners by SCGP.

    Parameters
    ----------
    scan : CornerSet or CornerProblem
        Scan corners (robot frame), or a whole problem (then ``cmap`` is taken from it).
    cmap : CornerSet, optional
        Map corners.
    kernel, position_tol, angle_tol, support_weighting
        See :func:`corner_affinity`.

    Returns
    -------
    DataAssociation
    """
    from scgp_robust.spectral import scgp

    if isinstance(scan, CornerProblem):
        scan, cmap = scan.scan, scan.map
    if cmap is None:
        raise ValueError("cmap (the map corners) is required when scan is a CornerSet.")
    hyps = corner_hypotheses(scan, cmap)
    labels = tuple(cmap.labels[m] + scan.labels[s] for s, m in hyps.tolist())
    if hyps.shape[0] == 0:
        return DataAssociation(
            hyps, labels, np.zeros((0, 0)), np.zeros(0), np.zeros(0, bool),
            np.zeros((0, 2), np.int64), 0.0, 0.0, 0.0, None,
        )
    A = corner_affinity(
        scan,
        cmap,
        hyps,
        kernel=kernel,
        position_tol=position_tol,
        angle_tol=angle_tol,
        support_weighting=support_weighting,
    )
    # Every hypothesis is fully consistent with itself: the unit shift (the
    # self-affinity, section IV-D) leaves the eigenvectors alone but keeps
    # the negative eigenvalues of the zero-diagonal matrix from competing
    # with the positive ones in the block iteration that measures ambiguity.
    res = scgp(A, shift=1.0)
    mask = np.asarray(res.mask, dtype=bool)
    if not np.any(A):
        # Nothing is consistent with anything: no evidence for any match.
        mask = np.zeros_like(mask)
    # One-to-one: the strongest hypothesis wins each scan and map corner.
    order = np.flatnonzero(mask)[np.argsort(-res.indicator[mask], kind="stable")]
    used_s: set[int] = set()
    used_m: set[int] = set()
    keep = []
    for h in order:
        s, m = (int(v) for v in hyps[h])
        if s not in used_s and m not in used_m:
            keep.append(h)
            used_s.add(s)
            used_m.add(m)
    keep_idx = np.sort(np.asarray(keep, dtype=np.int64))
    matches = hyps[keep_idx] if keep else np.zeros((0, 2), np.int64)
    return DataAssociation(
        hypotheses=hyps,
        labels=labels,
        affinity=A,
        indicator=np.asarray(res.indicator, dtype=np.float64),
        mask=mask,
        matches=matches,
        ambiguity=float(res.ambiguity),
        eigenvalue=float(res.eigenvalue),
        score=float(res.score),
        pose=_fit_pose(scan, cmap, matches),
    )


@dataclass(frozen=True)
class MatchScores:
    """Precision and recall of correspondences.

    Attributes
    ----------
    precision : float
        Correct matches over returned matches (1.0 when none returned).
    recall : float
        Correct matches over true correspondences.
    n_matches, n_true : int
    """

    precision: float
    recall: float
    n_matches: int
    n_true: int


def match_scores(matches: np.ndarray, true_matches: np.ndarray) -> MatchScores:
    """Compare (scan, map) index pairs with the true ones.

    Returns
    -------
    MatchScores
    """
    got = {tuple(m) for m in np.asarray(matches, dtype=np.int64).reshape(-1, 2).tolist()}
    true = {tuple(m) for m in np.asarray(true_matches, dtype=np.int64).reshape(-1, 2).tolist()}
    tp = len(got & true)
    return MatchScores(
        precision=tp / len(got) if got else 1.0,
        recall=tp / len(true) if true else 1.0,
        n_matches=len(got),
        n_true=len(true),
    )


def leading_eigenvectors(A: np.ndarray, k: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` eigenpairs of largest magnitude of a small symmetric matrix.

    For figures like the paper's Fig. 8 (a dense eigendecomposition of a
    matrix of a few hundred hypotheses at most, not the SCGP solver). Each
    vector is oriented to a positive sum. When the two leading eigenvalues
    are equal, any rotation of their eigenvectors is as valid; the one with
    the most concentrated entries is returned, so that each vector shows one
    of the competing explanations, as in the paper's figure.

    Returns
    -------
    values : ndarray of shape (k,)
    vectors : ndarray of shape (H, k)
    """
    M = np.asarray(A, dtype=np.float64)
    k = check_int(k, "k", minimum=1, maximum=M.shape[0])
    w, V = np.linalg.eigh(M)
    order = np.argsort(-np.abs(w), kind="stable")[:k]
    w, V = w[order], V[:, order].copy()
    if k >= 2 and abs(abs(w[0]) - abs(w[1])) <= 1e-9 * max(abs(w[0]), 1e-300):
        # Rotate within the 2-D eigenspace to maximize the fourth-power sum
        # (a varimax criterion), which localizes each vector on one cluster.
        ang = np.linspace(0.0, np.pi / 2, 721)
        c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
        v1 = c * V[:, 0] + s * V[:, 1]
        v2 = -s * V[:, 0] + c * V[:, 1]
        best = int(np.argmax(np.sum(v1**4 + v2**4, axis=1)))
        V[:, 0], V[:, 1] = v1[best], v2[best]
    V *= np.where(V.sum(axis=0) < 0, -1.0, 1.0)
    return w, V

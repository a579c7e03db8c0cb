"""Outlier rejection for range-only SLAM (Olson et al., RSS 2005, section V-A).

A survey vehicle ranges to fixed beacons; interference produces bursts of
spurious ranges, multipath ranges at multiples of the true one and long
gaps. Every range measurement is a hypothesis ("measurement *i* is an
inlier"); two measurements to the same beacon are consistent when their
range circles around the dead-reckoned vehicle positions intersect, which
also bounds the change in range by the distance travelled between them.
SCGP then selects the best-connected set of measurements, either causally
over a sliding window or over the whole mission.

The module also provides the paper's two baselines (a median window and
gating on a prior) and a least-squares beacon initialisation from the
inliers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from scgp_robust._validation import check_fraction, check_int, check_threshold, make_rng

__all__ = [
    "INLIER",
    "SPURIOUS",
    "MULTIPATH",
    "RangeSurvey",
    "simulate_range_survey",
    "range_consistency_matrix",
    "RangeOutlierFilter",
    "median_window_filter",
    "prior_gating_filter",
    "LabelScores",
    "label_scores",
    "BeaconEstimate",
    "locate_beacons",
]

#: Measurement kinds in :attr:`RangeSurvey.kind`.
INLIER, SPURIOUS, MULTIPATH = 0, 1, 2


# --------------------------------------------------------------------------- simulation


@dataclass(frozen=True)
class RangeSurvey:
    """A simulated range-only survey, one row per range measurement.

    Measurements are sorted by time. Only ``times``, ``beacon``,
    ``ranges``, ``dr_positions`` and ``odometry`` are available to a
    filter; the other fields are the simulation's truth.

    Attributes
    ----------
    times : ndarray of shape (N,)
        Measurement times in seconds, non-decreasing.
    beacon : ndarray of shape (N,), int
        Index of the beacon each range refers to (the transponders reply on
        distinct channels, so the identity is known; only the value is
        unreliable).
    ranges : ndarray of shape (N,)
        Measured ranges in metres.
    dr_positions : ndarray of shape (N, 2)
        Dead-reckoned vehicle position at each measurement.
    odometry : ndarray of shape (N,)
        Dead-reckoned distance travelled since the start, at each measurement.
    true_positions : ndarray of shape (N, 2)
        True vehicle position at each measurement.
    kind : ndarray of shape (N,), int
        :data:`INLIER`, :data:`SPURIOUS` or :data:`MULTIPATH`.
    beacons : ndarray of shape (B, 2)
        True beacon positions.
    trajectory_times, true_trajectory, dr_trajectory : ndarray
        The vehicle's path sampled at 1 Hz, true and dead-reckoned.
    range_sigma : float
        Standard deviation of the genuine range noise.
    max_range : float
        Largest range the receiver reports.
    speed : float
        Nominal vehicle speed in m/s.
    seed : int or None
        Seed the survey was simulated with.
    """

    times: np.ndarray
    beacon: np.ndarray
    ranges: np.ndarray
    dr_positions: np.ndarray
    odometry: np.ndarray
    true_positions: np.ndarray
    kind: np.ndarray
    beacons: np.ndarray
    trajectory_times: np.ndarray
    true_trajectory: np.ndarray
    dr_trajectory: np.ndarray
    range_sigma: float
    max_range: float
    speed: float
    seed: int | None = None

    @property
    def is_inlier(self) -> np.ndarray:
        """Ground-truth inlier labels, shape (N,), bool."""
        return self.kind == INLIER

    @property
    def n_measurements(self) -> int:
        """Number of range measurements."""
        return int(self.times.shape[0])

    @property
    def n_beacons(self) -> int:
        """Number of beacons."""
        return int(self.beacons.shape[0])

    def with_ranges(self, ranges: np.ndarray) -> RangeSurvey:
        """Return a copy with the measured ranges replaced (same truth labels)."""
        r = np.array(ranges, dtype=np.float64, copy=True)
        if r.shape != self.ranges.shape:
            raise ValueError(
                f"ranges must have shape {self.ranges.shape}, got {r.shape}."
            )
        return replace(self, ranges=r)


def _lawnmower_waypoints(half: float, spacing: float) -> np.ndarray:
    ys = np.arange(-half, half + 1e-9, spacing)
    pts = []
    for k, y in enumerate(ys):
        xs = (-half, half) if k % 2 == 0 else (half, -half)
        pts.extend([(xs[0], y), (xs[1], y)])
    # Go back along the perimeter so that a long mission repeats without a jump.
    pts.append((-half, ys[-1]))
    pts.append((-half, -half))
    return np.asarray(pts, dtype=np.float64)


def _loop_waypoints(half: float) -> np.ndarray:
    # A rounded rectangle ("racetrack") sampled densely enough to look smooth.
    t = np.linspace(0.0, 2.0 * np.pi, 73)
    x = half * np.sign(np.cos(t)) * np.abs(np.cos(t)) ** 0.3
    y = 0.7 * half * np.sign(np.sin(t)) * np.abs(np.sin(t)) ** 0.3
    return np.column_stack([x, y])


def _follow_polyline(waypoints: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and headings at arc lengths ``s`` along a closed-by-repetition polyline."""
    seg = np.diff(waypoints, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    keep = seg_len > 1e-9
    seg, seg_len = seg[keep], seg_len[keep]
    starts = waypoints[:-1][keep]
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    total = cum[-1]
    # Repeat the pattern (alternating direction) when the mission outlasts it.
    lap = np.floor(s / total).astype(int)
    u = s - lap * total
    backward = lap % 2 == 1
    u = np.where(backward, total - u, u)
    k = np.clip(np.searchsorted(cum, u, side="right") - 1, 0, seg.shape[0] - 1)
    frac = (u - cum[k]) / seg_len[k]
    pos = starts[k] + frac[:, None] * seg[k]
    heading = np.arctan2(seg[k, 1], seg[k, 0])
    heading = np.where(backward, heading + np.pi, heading)
    return pos, heading


def _intervals_mask(t: np.ndarray, intervals: np.ndarray) -> np.ndarray:
    if intervals.size == 0:
        return np.zeros(t.shape, dtype=bool)
    inside = (t[:, None] >= intervals[None, :, 0]) & (t[:, None] < intervals[None, :, 1])
    return np.any(inside, axis=1)


def simulate_range_survey(
    seed: int | None = 0,
    *,
    duration: float = 3600.0,
    pattern: str = "lawnmower",
    area: float = 1200.0,
    track_spacing: float = 200.0,
    speed: float = 1.5,
    beacons: Sequence[Sequence[float]] | np.ndarray | None = None,
    ping_intervals: Sequence[float] = (4.0, 4.0, 15.0, 20.0),
    detection_prob: float = 0.9,
    range_sigma: float = 1.0,
    max_range: float = 2500.0,
    heading_bias_deg: float = 0.5,
    speed_scale_error: float = 0.03,
    heading_walk_deg: float = 0.02,
    n_bursts: int = 8,
    burst_duration: tuple[float, float] = (30.0, 120.0),
    burst_rate: float = 1.0,
    burst_replace_prob: float = 0.6,
    bunched_fraction: float = 0.3,
    bunch_spread: float = 25.0,
    multipath_prob: float = 0.1,
    n_gaps: int = 2,
    gap_duration: tuple[float, float] = (300.0, 700.0),
    gap_beacons: Sequence[int] = (2, 3),
) -> RangeSurvey:
    """Simulate a survey vehicle ranging to fixed beacons under heavy interference.

    The vehicle follows a lawn-mower (or loop) pattern at constant speed. Its
    dead reckoning integrates speed and heading with a constant heading bias,
    a speed scale error and a heading random walk, so the dead-reckoned track
    drifts away from the truth. Each beacon replies at its own interval (two
    fast, two slow by default) with a detection probability. Interference:

    * **bursts** (like the synthetic-aperture-sonar interference of the
      paper): time intervals during which every beacon channel receives
      ``burst_rate`` extra spurious ranges per reply interval (a false
      detection can only happen while the receiver listens for that
      beacon, so it scales with the beacon's reply rate) and genuine replies are replaced
      by spurious ones with probability ``burst_replace_prob``. A fraction
      ``bunched_fraction`` of the bursts produce *bunched* ranges (a ghost
      value with a jitter of ``bunch_spread`` metres, which a median window
      accepts when it dominates) instead of uniform ones;
    * **multipath**: a genuine reply is reported at 2 or 3 times the true
      range with probability ``multipath_prob``;
    * **gaps**: the beacons in ``gap_beacons`` are silent for ``n_gaps``
      long intervals each.

    Parameters
    ----------
    seed : int or None
        Seed of the private random generator; the same seed gives the same
        survey, bit for bit.
    duration : float
        Mission length in seconds.
    pattern : {"lawnmower", "loop"}
        Vehicle path.
    area : float
        Side of the square survey area in metres (centred on the origin).
    track_spacing : float
        Distance between lawn-mower legs.
    speed : float
        Vehicle speed in m/s.
    beacons : array-like of shape (B, 2), optional
        Beacon positions; by default four beacons around the survey area.
    ping_intervals : sequence of float
        Reply interval of each beacon in seconds (length B).
    detection_prob : float
        Probability that a reply is received at all.
    range_sigma : float
        Standard deviation of genuine ranges in metres.
    max_range : float
        Largest reported range; spurious ranges are uniform on [0, max_range].
    heading_bias_deg, speed_scale_error, heading_walk_deg : float
        Dead-reckoning errors: constant heading bias, relative speed error
        and heading random walk per √s.
    n_bursts : int
        Number of interference bursts.
    burst_duration : (float, float)
        Range of burst lengths in seconds.
    burst_rate : float
        Spurious ranges per reply interval of each beacon during a burst.
    burst_replace_prob : float
        Probability that a genuine reply inside a burst is lost and replaced
        by a spurious range.
    bunched_fraction : float
        Fraction of bursts whose spurious ranges are bunched around a ghost value.
    bunch_spread : float
        Standard deviation of the bunched ranges around the ghost value.
    multipath_prob : float
        Probability that a genuine reply is a multipath range.
    n_gaps : int
        Number of long gaps per beacon in ``gap_beacons``.
    gap_duration : (float, float)
        Range of gap lengths in seconds.
    gap_beacons : sequence of int
        Beacons that suffer long gaps.

    Returns
    -------
    RangeSurvey
    """
    duration = check_threshold(duration, "duration")
    speed = check_threshold(speed, "speed")
    range_sigma = check_threshold(range_sigma, "range_sigma")
    max_range = check_threshold(max_range, "max_range")
    detection_prob = check_fraction(detection_prob, "detection_prob")
    n_bursts = check_int(n_bursts, "n_bursts", minimum=0)
    n_gaps = check_int(n_gaps, "n_gaps", minimum=0)
    if pattern not in ("lawnmower", "loop"):
        raise ValueError(f"pattern must be 'lawnmower' or 'loop', got {pattern!r}.")
    rng = make_rng(seed)
    half = area / 2.0

    if beacons is None:
        base = np.array([[-0.85, -0.75], [0.9, -0.8], [0.8, 0.9], [-0.95, 0.8]]) * half
        beacon_xy = base + rng.uniform(-0.08, 0.08, size=base.shape) * half
    else:
        beacon_xy = np.array(beacons, dtype=np.float64, copy=True)
        if beacon_xy.ndim != 2 or beacon_xy.shape[1] != 2 or beacon_xy.shape[0] < 1:
            raise ValueError(f"beacons must have shape (B, 2), got {beacon_xy.shape}.")
    n_b = beacon_xy.shape[0]
    intervals = np.asarray(ping_intervals, dtype=np.float64)
    if intervals.shape != (n_b,) or np.any(intervals <= 0):
        raise ValueError(
            f"ping_intervals must hold {n_b} positive intervals (one per beacon), got {intervals}."
        )

    # 1 Hz true and dead-reckoned trajectory.
    traj_t = np.arange(0.0, duration + 1.0, 1.0)
    waypoints = (
        _lawnmower_waypoints(half * 0.8, track_spacing)
        if pattern == "lawnmower"
        else _loop_waypoints(half * 0.8)
    )
    true_xy, heading = _follow_polyline(waypoints, speed * traj_t)
    step = np.diff(true_xy, axis=0)
    step_len = np.hypot(step[:, 0], step[:, 1])
    true_head = np.arctan2(step[:, 1], step[:, 0])
    walk = np.cumsum(rng.normal(0.0, np.deg2rad(heading_walk_deg), size=step_len.shape))
    dr_head = true_head + np.deg2rad(heading_bias_deg) + walk
    dr_len = step_len * (1.0 + speed_scale_error) * (1.0 + rng.normal(0.0, 0.01, step_len.shape))
    dr_step = dr_len[:, None] * np.column_stack([np.cos(dr_head), np.sin(dr_head)])
    dr_xy = np.vstack([true_xy[:1], true_xy[:1] + np.cumsum(dr_step, axis=0)])
    odo = np.concatenate([[0.0], np.cumsum(dr_len)])

    # Interference bursts and gaps.
    # Bursts and gaps are capped so that short missions stay well defined.
    b_len = np.minimum(rng.uniform(*burst_duration, size=n_bursts), 0.25 * duration)
    b_start = rng.uniform(0.0, duration - b_len.max(initial=0.0), size=n_bursts)
    bursts = np.column_stack([b_start, b_start + b_len])
    bunched = rng.random(n_bursts) < bunched_fraction

    times, beac, kind = [], [], []
    for b in range(n_b):
        t = np.arange(rng.uniform(0, intervals[b]), duration, intervals[b])
        t = t + rng.uniform(-0.2, 0.2, t.shape) * intervals[b]
        t = t[(t >= 0) & (t <= duration)]
        t = t[rng.random(t.shape) < detection_prob]
        if b in gap_beacons and n_gaps > 0:
            g_len = np.minimum(rng.uniform(*gap_duration, size=n_gaps), 0.25 * duration)
            g_start = rng.uniform(0.0, duration - g_len.max(), size=n_gaps)
            t = t[~_intervals_mask(t, np.column_stack([g_start, g_start + g_len]))]
        k = np.zeros(t.shape, dtype=np.int8)
        in_burst = _intervals_mask(t, bursts)
        k[in_burst & (rng.random(t.shape) < burst_replace_prob)] = SPURIOUS
        k[(k == INLIER) & (rng.random(t.shape) < multipath_prob)] = MULTIPATH
        # Extra spurious replies during bursts.
        extra = [
            rng.uniform(s, e, size=rng.poisson(burst_rate * (e - s) / intervals[b]))
            for s, e in bursts
        ]
        t_extra = np.concatenate(extra) if extra else np.zeros(0)
        t_all = np.concatenate([t, t_extra])
        k_all = np.concatenate([k, np.full(t_extra.shape, SPURIOUS, dtype=np.int8)])
        times.append(t_all)
        beac.append(np.full(t_all.shape, b, dtype=np.int64))
        kind.append(k_all)
    times_a = np.concatenate(times)
    beac_a = np.concatenate(beac)
    kind_a = np.concatenate(kind)
    order = np.argsort(times_a, kind="stable")
    times_a, beac_a, kind_a = times_a[order], beac_a[order], kind_a[order]

    def interp(xy: np.ndarray) -> np.ndarray:
        return np.column_stack(
            [np.interp(times_a, traj_t, xy[:, 0]), np.interp(times_a, traj_t, xy[:, 1])]
        )

    pos_true = interp(true_xy)
    pos_dr = interp(dr_xy)
    odo_m = np.interp(times_a, traj_t, odo)
    true_r = np.hypot(*(pos_true - beacon_xy[beac_a]).T)
    ranges = true_r + rng.normal(0.0, range_sigma, size=true_r.shape)

    mp = kind_a == MULTIPATH
    ranges[mp] = true_r[mp] * rng.integers(2, 4, size=int(mp.sum())) + rng.normal(
        0.0, range_sigma, size=int(mp.sum())
    )
    sp_idx = np.flatnonzero(kind_a == SPURIOUS)
    spurious = rng.uniform(0.0, max_range, size=sp_idx.shape)
    # Bunched bursts: a ghost value that wanders slowly, per burst and beacon.
    for j in np.flatnonzero(bunched):
        s, e = bursts[j]
        for b in range(n_b):
            sel = (times_a[sp_idx] >= s) & (times_a[sp_idx] < e) & (beac_a[sp_idx] == b)
            if not np.any(sel):
                continue
            # A fixed ghost delay with a timing jitter of tens of metres: tight
            # enough for a median window, but jumping by more than the vehicle
            # can travel between consecutive replies.
            ghost = rng.uniform(0.1, 0.9) * max_range
            spurious[sel] = ghost + rng.normal(0.0, bunch_spread, int(sel.sum()))
    ranges[sp_idx] = spurious
    ranges = np.clip(ranges, 0.0, max_range)

    return RangeSurvey(
        times=times_a,
        beacon=beac_a,
        ranges=ranges,
        dr_positions=pos_dr,
        odometry=odo_m,
        true_positions=pos_true,
        kind=kind_a,
        beacons=beacon_xy,
        trajectory_times=traj_t,
        true_trajectory=true_xy,
        dr_trajectory=dr_xy,
        range_sigma=float(range_sigma),
        max_range=float(max_range),
        speed=float(speed),
        seed=seed if isinstance(seed, int) else None,
    )


# --------------------------------------------------------------------------- consistency


def range_consistency_matrix(
    positions: np.ndarray,
    ranges: np.ndarray,
    odometry: np.ndarray | None = None,
    *,
    range_sigma: float = 1.0,
    n_sigma: float = 3.0,
    drift_rate: float = 0.05,
    max_range: float | None = None,
    kernel: str = "boolean",
    weighting: str = "information",
    inconsistency_penalty: float = 3.0,
) -> np.ndarray:
    """Pairwise consistency of range measurements to one beacon.

    Measurements *i* and *j* (ranges ``r_i``, ``r_j`` from dead-reckoned
    positions ``p_i``, ``p_j`` at distance ``d_ij``) are consistent when
    their circles intersect::

        |r_i - r_j| <= d_ij + s_ij   and   r_i + r_j >= d_ij - s_ij.

    The first condition is also the motion constraint: the range cannot
    change by more than the distance travelled. The slack
    ``s_ij = n_sigma * sqrt(2) * range_sigma + drift_rate * |o_i - o_j|``
    covers range noise and the dead-reckoning drift accumulated over the
    odometry distance ``|o_i - o_j|`` travelled between the two.

    Parameters
    ----------
    positions : array-like of shape (N, 2)
        Dead-reckoned vehicle positions.
    ranges : array-like of shape (N,)
        Measured ranges.
    odometry : array-like of shape (N,), optional
        Dead-reckoned distance travelled at each measurement. Without it the
        slack has no drift term.
    range_sigma : float
        Standard deviation of genuine ranges.
    n_sigma : float
        Width of the noise allowance in standard deviations of a range difference.
    drift_rate : float
        Dead-reckoning error per metre travelled.
    max_range : float, optional
        The receiver's maximum range; needed by the chance-level weightings.
        ``p_ij = min(1, 2 (d_ij + s_ij) / max_range)`` is the probability that
        a range drawn uniformly on ``[0, max_range]`` passes the test against
        a given one.
    kernel : {"boolean", "gaussian"}
        ``"boolean"``: 1 when consistent. ``"gaussian"``: ``exp(-e² / 2σ²)``
        of the amount ``e`` by which the tests are violated beyond the drift
        allowance, with ``σ = sqrt(2) * range_sigma``.
    weighting : {"information", "chance", "none"}
        ``"none"``: the consistency ``c_ij`` itself (the paper's boolean test).
        ``"chance"``: ``c_ij - p_ij``; a uniform outlier then has an expected
        affinity of zero (the paper's "DC offset", section IV-D).
        ``"information"`` (default): ``-log(p_ij) * (c_ij - κ (1 - c_ij))``.
        Agreements weigh by how unlikely they are by chance, so two ranges a
        few seconds apart, which must agree within metres, count far more
        than two ranges taken a kilometre apart, which agree with almost
        anything; a failed test counts against the pair. Without this the
        many weak long-baseline agreements let an outlier with a typical
        range join the inliers.
    inconsistency_penalty : float
        ``κ`` above.
    Returns
    -------
    ndarray of shape (N, N)
        Symmetric float64 affinity with a zero diagonal.
    """
    p = np.asarray(positions, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or r.shape != (p.shape[0],):
        raise ValueError(
            f"positions must have shape (N, 2) and ranges shape (N,), got {p.shape} and {r.shape}."
        )
    if kernel not in ("boolean", "gaussian"):
        raise ValueError(f"kernel must be 'boolean' or 'gaussian', got {kernel!r}.")
    if weighting not in ("none", "chance", "information"):
        raise ValueError(
            f"weighting must be 'none', 'chance' or 'information', got {weighting!r}."
        )
    if weighting != "none":
        if max_range is None:
            raise ValueError(f"weighting={weighting!r} needs max_range (the receiver's maximum).")
        max_range = check_threshold(max_range, "max_range")
    d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    dr = np.abs(r[:, None] - r[None, :])
    rs = r[:, None] + r[None, :]
    if odometry is not None:
        o = np.asarray(odometry, dtype=np.float64)
        drift = drift_rate * np.abs(o[:, None] - o[None, :])
    else:
        drift = np.zeros_like(d)
    noise = n_sigma * np.sqrt(2.0) * range_sigma
    excess = np.maximum(np.maximum(dr - d, d - rs) - drift, 0.0)
    if kernel == "boolean":
        A = (excess <= noise).astype(np.float64)
    else:
        A = np.exp(-0.5 * (excess / (np.sqrt(2.0) * range_sigma)) ** 2)
    if weighting != "none":
        p_chance = np.clip(2.0 * (d + drift + noise) / max_range, 1e-12, 1.0)
        if weighting == "chance":
            A -= p_chance
        else:
            # An agreement is worth its surprise, -log p: passing a tight test
            # by chance is unlikely, passing a loose one is not. Failing a
            # test is evidence that one of the two is an outlier.
            info = -np.log(p_chance)
            A = info * (A - inconsistency_penalty * (1.0 - A))
    np.fill_diagonal(A, 0.0)
    return A


# --------------------------------------------------------------------------- SCGP filter


def _scgp():
    # Imported lazily so that this module can be imported (and its simulator
    # used) independently of the spectral core.
    from scgp_robust.spectral import scgp

    return scgp


class RangeOutlierFilter:
    """SCGP outlier filter for range measurements, causal or batch.

    Causal use (:meth:`update`, :meth:`filter_causal`) classifies each
    measurement once, when it arrives, from the measurements of the same
    beacon in a sliding window of the past ``window`` seconds plus the new
    one; the decision never changes afterwards. Batch use
    (:meth:`filter_batch`) runs SCGP once per beacon over the whole mission.

    Parameters
    ----------
    window : float
        Length of the sliding window in seconds.
    max_window_size : int
        Most recent measurements kept per beacon in the window (bounds the
        cost of one update during interference bursts).
    min_support : int
        Smallest selected set that counts as a confirmed track; a measurement
        in a smaller set is rejected (e.g. the first replies after a gap).
    range_sigma, n_sigma, drift_rate, kernel
        Passed to :func:`range_consistency_matrix`.
    max_range : float
        Receiver's maximum range (a sensor constant, not estimated from the
        data, so that the causal filter never looks ahead), used by the
        chance-level weighting.
    weighting : {"information", "chance", "none"}
        How agreements are weighed, see :func:`range_consistency_matrix`;
        ``"none"`` is the paper's plain boolean test.
    inconsistency_penalty : float
        Weight of a failed test under ``weighting="information"``.
    max_iter : int
        Power iterations per SCGP call (a few suffice to rank the items).
    """

    def __init__(
        self,
        *,
        window: float = 300.0,
        max_window_size: int = 150,
        min_support: int = 4,
        range_sigma: float = 1.0,
        n_sigma: float = 3.0,
        drift_rate: float = 0.05,
        max_range: float = 2500.0,
        kernel: str = "boolean",
        weighting: str = "information",
        inconsistency_penalty: float = 3.0,
        max_iter: int = 15,
    ) -> None:
        self.window = check_threshold(window, "window")
        self.max_window_size = check_int(max_window_size, "max_window_size", minimum=2)
        self.min_support = check_int(min_support, "min_support", minimum=1)
        self.range_sigma = check_threshold(range_sigma, "range_sigma")
        self.n_sigma = check_threshold(n_sigma, "n_sigma")
        self.drift_rate = check_threshold(drift_rate, "drift_rate", allow_zero=True)
        self.max_range = check_threshold(max_range, "max_range")
        if kernel not in ("boolean", "gaussian"):
            raise ValueError(f"kernel must be 'boolean' or 'gaussian', got {kernel!r}.")
        if weighting not in ("none", "chance", "information"):
            raise ValueError(
                f"weighting must be 'none', 'chance' or 'information', got {weighting!r}."
            )
        self.kernel = kernel
        self.weighting = weighting
        self.inconsistency_penalty = check_threshold(
            inconsistency_penalty, "inconsistency_penalty", allow_zero=True
        )
        self.max_iter = check_int(max_iter, "max_iter")
        self.reset()

    def reset(self) -> None:
        """Forget all past measurements."""
        self._history: dict[int, list[tuple[float, float, float, float, float]]] = {}

    def _affinity(self, pos: np.ndarray, r: np.ndarray, odo: np.ndarray) -> np.ndarray:
        return range_consistency_matrix(
            pos,
            r,
            odo,
            range_sigma=self.range_sigma,
            n_sigma=self.n_sigma,
            drift_rate=self.drift_rate,
            max_range=self.max_range,
            kernel=self.kernel,
            weighting=self.weighting,
            inconsistency_penalty=self.inconsistency_penalty,
        )

    def _select(self, A: np.ndarray) -> np.ndarray:
        n = A.shape[0]
        if n < self.min_support:
            return np.zeros(n, dtype=bool)
        # A signed affinity can have a large negative eigenvalue (a burst of
        # mutually inconsistent outliers); shifting by half the Gershgorin
        # radius makes the positive end of the spectrum, the inlier cluster,
        # dominate the power iteration.
        shift = 0.5 * float(np.abs(A).sum(axis=1).max()) if self.weighting != "none" else 0.0
        res = _scgp()(A, shift=shift, max_iter=self.max_iter, compute_ambiguity=False)
        mask = np.asarray(res.mask, dtype=bool)
        if mask.sum() < self.min_support:
            return np.zeros(n, dtype=bool)
        return mask

    def update(
        self,
        time: float,
        position: Sequence[float],
        range_: float,
        beacon: int = 0,
        odometry: float | None = None,
    ) -> bool:
        """Classify one new measurement from the past window and itself.

        Parameters
        ----------
        time : float
            Measurement time in seconds; must not precede earlier updates of
            the same beacon.
        position : (float, float)
            Dead-reckoned vehicle position.
        range_ : float
            Measured range.
        beacon : int
            Beacon index.
        odometry : float, optional
            Dead-reckoned distance travelled so far (enables the drift slack).

        Returns
        -------
        bool
            True when the measurement is classified as an inlier.
        """
        hist = self._history.setdefault(int(beacon), [])
        if hist and time < hist[-1][0]:
            raise ValueError(
                f"measurements must arrive in time order; got time {time} after {hist[-1][0]}."
            )
        odo = float("nan") if odometry is None else float(odometry)
        hist.append((float(time), float(position[0]), float(position[1]), float(range_), odo))
        # Drop what fell out of the window; the list stays short.
        cut = 0
        while cut < len(hist) and hist[cut][0] < time - self.window:
            cut += 1
        cut = max(cut, len(hist) - self.max_window_size)
        if cut:
            del hist[:cut]
        w = np.asarray(hist)
        odo_arr = None if np.isnan(w[:, 4]).any() else w[:, 4]
        A = self._affinity(w[:, 1:3], w[:, 3], odo_arr)
        return bool(self._select(A)[-1])

    def filter_causal(self, survey: RangeSurvey) -> np.ndarray:
        """Classify every measurement of ``survey`` causally, in time order.

        Starts from an empty history (the filter is reset first).

        Returns
        -------
        ndarray of shape (N,), bool
            Inlier labels; label *i* depends only on measurements ``<= i``.
        """
        self.reset()
        out = np.zeros(survey.n_measurements, dtype=bool)
        for i in range(survey.n_measurements):
            out[i] = self.update(
                survey.times[i],
                survey.dr_positions[i],
                survey.ranges[i],
                int(survey.beacon[i]),
                survey.odometry[i],
            )
        return out

    def filter_batch(self, survey: RangeSurvey) -> np.ndarray:
        """Classify all measurements at once, with past and future context.

        The mission is cut, per beacon, into segments of half a window; the
        measurements of each segment are labelled by one SCGP over the
        window centred on it, so every decision sees a quarter to half a
        window of data on both sides. A single SCGP over the whole mission
        would be worse, not better: between far-apart measurements the
        intersection test is nearly always passed, so those pairs carry
        almost no information but let outliers whose range is typical of
        the mission connect to many inliers.

        Returns
        -------
        ndarray of shape (N,), bool
            Inlier labels.
        """
        out = np.zeros(survey.n_measurements, dtype=bool)
        half = self.window / 2.0
        for b in np.unique(survey.beacon):
            idx = np.flatnonzero(survey.beacon == b)
            t = survey.times[idx]
            seg = np.floor((t - t[0]) / half).astype(np.int64)
            lo = np.searchsorted(t, t[0] + (np.arange(seg[-1] + 1) - 0.5) * half, side="left")
            hi = np.searchsorted(t, t[0] + (np.arange(seg[-1] + 1) + 1.5) * half, side="left")
            for k in np.unique(seg):
                w = idx[lo[k] : hi[k]]
                A = self._affinity(survey.dr_positions[w], survey.ranges[w], survey.odometry[w])
                mask = self._select(A)
                inside = seg[lo[k] : hi[k]] == k
                out[w[inside]] = mask[inside]
        return out


# --------------------------------------------------------------------------- baselines


def median_window_filter(
    survey: RangeSurvey,
    *,
    window: float = 40.0,
    threshold: float = 40.0,
    min_count: int = 3,
) -> np.ndarray:
    """Causal median-window filter (the paper's first baseline).

    A measurement is accepted when it lies within ``threshold`` of the median
    of the same beacon's ranges in the past ``window`` seconds (itself
    included), provided the window holds at least ``min_count`` ranges.

    Parameters
    ----------
    survey : RangeSurvey
    window : float
        Window length in seconds.
    threshold : float
        Largest accepted deviation from the median in metres; it must allow
        for the range change over half a window (about ``speed * window / 2``).
    min_count : int
        Smallest window that yields a decision (smaller ones reject).

    Returns
    -------
    ndarray of shape (N,), bool
    """
    window = check_threshold(window, "window")
    threshold = check_threshold(threshold, "threshold")
    out = np.zeros(survey.n_measurements, dtype=bool)
    for b in np.unique(survey.beacon):
        idx = np.flatnonzero(survey.beacon == b)
        t, r = survey.times[idx], survey.ranges[idx]
        start = np.searchsorted(t, t - window, side="left")
        for k in range(idx.size):
            w = r[start[k] : k + 1]
            if w.size >= min_count:
                out[idx[k]] = abs(r[k] - np.median(w)) <= threshold
    return out


def prior_gating_filter(
    survey: RangeSurvey,
    beacon_prior: np.ndarray,
    *,
    gate: float = 60.0,
) -> np.ndarray:
    """Gate ranges on a prior beacon map (the paper's second baseline).

    A measurement is accepted when it is within ``gate`` of the range
    predicted from the dead-reckoned position and the prior beacon position.
    The gate must cover the prior's error plus the dead-reckoning drift, so it
    either grows wide (accepting outliers) or rejects inliers once the
    vehicle has drifted.

    Parameters
    ----------
    survey : RangeSurvey
    beacon_prior : array-like of shape (B, 2)
        Prior beacon positions.
    gate : float
        Largest accepted innovation in metres.

    Returns
    -------
    ndarray of shape (N,), bool
    """
    prior = np.asarray(beacon_prior, dtype=np.float64)
    if prior.shape != survey.beacons.shape:
        raise ValueError(
            f"beacon_prior must have shape {survey.beacons.shape}, got {prior.shape}."
        )
    gate = check_threshold(gate, "gate")
    pred = np.hypot(*(survey.dr_positions - prior[survey.beacon]).T)
    return np.abs(survey.ranges - pred) <= gate


# --------------------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class LabelScores:
    """Precision and recall of inlier labels against the truth.

    Attributes
    ----------
    precision : float
        Fraction of accepted measurements that are genuine (1.0 when none accepted).
    recall : float
        Fraction of genuine measurements that are accepted.
    n_accepted, n_true : int
        Accepted and genuine measurement counts.
    """

    precision: float
    recall: float
    n_accepted: int
    n_true: int


def label_scores(labels: np.ndarray, truth: np.ndarray) -> LabelScores:
    """Precision/recall of boolean ``labels`` (True = inlier) against ``truth``.

    Returns
    -------
    LabelScores
    """
    labels = np.asarray(labels, dtype=bool)
    truth = np.asarray(truth, dtype=bool)
    if labels.shape != truth.shape:
        raise ValueError(f"labels and truth differ in shape: {labels.shape} vs {truth.shape}.")
    tp = int(np.count_nonzero(labels & truth))
    n_acc = int(labels.sum())
    n_true = int(truth.sum())
    return LabelScores(
        precision=tp / n_acc if n_acc else 1.0,
        recall=tp / n_true if n_true else 1.0,
        n_accepted=n_acc,
        n_true=n_true,
    )


# --------------------------------------------------------------------------- beacon initialisation


@dataclass(frozen=True)
class BeaconEstimate:
    """Beacon positions located from inlier ranges.

    Attributes
    ----------
    positions : ndarray of shape (B, 2)
        Estimated beacon positions (NaN rows for beacons with too few inliers).
    n_used : ndarray of shape (B,), int
        Inlier ranges used per beacon.
    rms : ndarray of shape (B,)
        RMS range residual per beacon after the fit.
    rotation : float
        Rotation of the drift correction in radians (always 0: a heading bias
        is unobservable from ranges, see :func:`locate_beacons`).
    scale : float
        Estimated dead-reckoning scale factor (1 without drift correction).
    origin : ndarray of shape (2,)
        The fixed point of the drift correction (the start of the survey).
    corrected_positions : ndarray of shape (N, 2)
        Dead-reckoned positions after the estimated drift correction.
    """

    positions: np.ndarray
    n_used: np.ndarray
    rms: np.ndarray
    rotation: float
    scale: float
    origin: np.ndarray
    corrected_positions: np.ndarray = field(repr=False)

    def errors(self, truth: np.ndarray) -> np.ndarray:
        """Euclidean error of each beacon against ``truth`` (B, 2)."""
        return np.hypot(*(self.positions - np.asarray(truth, dtype=np.float64)).T)


def _linear_trilateration(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    # r² = |p|² - 2 p·b + |b|² is linear in (b, |b|²): a closed-form start.
    M = np.column_stack([-2.0 * p, np.ones(p.shape[0])])
    y = r**2 - np.sum(p**2, axis=1)
    sol, *_ = np.linalg.lstsq(M, y, rcond=None)
    return sol[:2]


def _correct(p: np.ndarray, origin: np.ndarray, rot: float, scale: float) -> np.ndarray:
    c, s = np.cos(rot), np.sin(rot)
    q = p - origin
    return origin + scale * np.column_stack([c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1]])


def locate_beacons(
    survey: RangeSurvey,
    labels: np.ndarray,
    *,
    correct_drift: bool = True,
    min_ranges: int = 5,
    loss: str = "soft_l1",
) -> BeaconEstimate:
    """Locate the beacons from the ranges labelled as inliers.

    Each beacon is initialised in closed form by linearised trilateration
    (the squared-range equations are linear in the position and its squared
    norm), then all beacons are refined together by robust nonlinear least
    squares. With ``correct_drift`` the refinement also estimates the scale
    of the dead-reckoned track about its start point (a speed scale error,
    shared by all beacons): a minimal stand-in for the SLAM back end. A
    heading bias cannot be corrected from ranges alone: rotating the track
    and all beacons about the start leaves every range unchanged, so the
    beacons come out rotated by the heading bias.

    Parameters
    ----------
    survey : RangeSurvey
    labels : array-like of shape (N,), bool
        Inlier labels (e.g. from :class:`RangeOutlierFilter`).
    correct_drift : bool
        Estimate the dead-reckoning scale jointly with the beacons.
    min_ranges : int
        Beacons with fewer inliers are left as NaN.
    loss : str
        Loss of :func:`scipy.optimize.least_squares`: the robust default
        ``"soft_l1"`` absorbs a few remaining outliers; ``"linear"`` (plain
        least squares) shows what the outliers left by a filter cost.

    Returns
    -------
    BeaconEstimate
    """
    from scipy.optimize import least_squares

    labels = np.asarray(labels, dtype=bool)
    if labels.shape != (survey.n_measurements,):
        raise ValueError(
            f"labels must have shape ({survey.n_measurements},), got {labels.shape}."
        )
    n_b = survey.n_beacons
    origin = survey.dr_trajectory[0].copy()
    est = np.full((n_b, 2), np.nan)
    n_used = np.array([np.count_nonzero(labels & (survey.beacon == b)) for b in range(n_b)])
    ok = n_used >= min_ranges
    for b in np.flatnonzero(ok):
        sel = labels & (survey.beacon == b)
        est[b] = _linear_trilateration(survey.dr_positions[sel], survey.ranges[sel])

    sel = labels & ok[survey.beacon]
    p, r, bi = survey.dr_positions[sel], survey.ranges[sel], survey.beacon[sel]
    good = np.flatnonzero(ok)
    slot = np.full(n_b, -1)
    slot[good] = np.arange(good.size)
    rot, scale = 0.0, 1.0
    if good.size:

        def residual(x: np.ndarray) -> np.ndarray:
            b = x[: 2 * good.size].reshape(-1, 2)
            q = _correct(p, origin, 0.0, x[-1]) if correct_drift else p
            return np.hypot(*(q - b[slot[bi]]).T) - r

        x0 = np.concatenate([est[good].ravel(), [1.0]])
        fit = least_squares(
            residual, x0, loss=loss, f_scale=3.0 * survey.range_sigma, x_scale="jac"
        )
        est[good] = fit.x[: 2 * good.size].reshape(-1, 2)
        if correct_drift:
            scale = float(fit.x[-1])
        res = fit.fun
    else:
        res = np.zeros(0)
    rms = np.full(n_b, np.nan)
    for b in good:
        rb = res[bi == b]
        rms[b] = float(np.sqrt(np.mean(rb**2))) if rb.size else np.nan
    return BeaconEstimate(
        positions=est,
        n_used=n_used,
        rms=rms,
        rotation=rot,
        scale=scale,
        origin=origin,
        corrected_positions=_correct(survey.dr_positions, origin, rot, scale),
    )

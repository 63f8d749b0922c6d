"""Clock defects the sync probe does not see: steps (jumps), stuck stamps and constant offsets.

Two independent pieces of evidence are used, both from the raw record itself:

* **The sample grid.** Every stream is produced at a nominal rate and numbers its samples
  (``seq``). Against ``seq * period`` a frame drop leaves the grid intact (the seq gap
  accounts for the missing time), while a clock step shifts every later stamp. The arrival
  clock (host) tells a clock step from a source pause: when a source stops producing, its
  arrivals stop too; when its clock steps, the host keeps receiving samples on time.
* **Motion.** Streams that observe the same motion (a camera and the arm's TCP speed) or
  that are causally linked with a known delay (raw device axes and the mapped target) move
  together. Cross-correlating motion magnitudes finds the residual offset between their
  clocks (what seed 002 found by hand: ~333 ms of encoder delay). Magnitudes are used, not
  signed components, so unit, scale, sign and frame differences between the two signals do
  not matter.

Sign convention throughout: an offset ``delta`` is how late a stream's stamps are against the
episode timeline; the corrected time is ``t - delta``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# ----------------------------------------------------------------------------------------------
# Stamps that cannot be trusted: stuck clocks and steps
# ----------------------------------------------------------------------------------------------


def stuck_stamps(seq: np.ndarray, t_event: np.ndarray) -> np.ndarray:
    """Samples stamped with exactly their predecessor's event time although seq advanced.

    A real clock never returns the same reading for two distinct samples; a stuck one does
    (``timestamp_duplicate``). The first sample of a run keeps its stamp, which was genuine.
    ``seq`` must already be free of duplicate deliveries.
    """
    stuck = np.zeros(len(seq), bool)
    stuck[1:] = (t_event[1:] == t_event[:-1]) & (seq[1:] > seq[:-1])
    return stuck


@dataclass(frozen=True)
class ClockStep:
    """A persistent change of a stream's stamps against its sample grid."""

    seq: int                # first sample stamped after the step
    t_s: float              # its stamp before any correction, episode timeline
    step_s: float           # how far the stamps moved (positive: later)
    uncertainty_s: float    # bound on the error of step_s
    kind: str               # "clock_jump" (arrivals kept pace) or "source_pause" (arrivals stopped too)


@dataclass(frozen=True)
class StepConfig:
    min_step_fraction: float = 0.25   # of the sample period: smaller steps hide in stamp quantisation
    noise_factor: float = 8.0         # x robust sigma of the stamps around their running median
    persist_samples: int = 5          # a level must hold this many samples to count as a step


@dataclass(frozen=True)
class StampReview:
    period_s: float          # sample period measured from the stamps (median per seq step)
    tolerance_s: float       # residual changes beyond this are defects
    steps: list[ClockStep]
    bad: np.ndarray          # stamps off the grid on their own (no persistent step): not trusted


def _robust_sigma(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _running_median(x: np.ndarray, half: int) -> np.ndarray:
    padded = np.pad(x.astype(np.float64), half, constant_values=np.nan)
    return np.nanmedian(np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1), axis=1)


def review_stamps(seq: np.ndarray, t_event: np.ndarray, t_arrival: np.ndarray, nominal_period_s: float,
                  cfg: StepConfig = StepConfig()) -> StampReview:
    """Steps of the event clock against the sample grid, told apart from drops and pauses.

    ``seq``/``t_event``/``t_arrival`` are one stream's unique samples in seq order (stuck stamps
    already removed), times on the episode timeline. The residual ``t - seq * period`` is flat
    for a healthy stream and for a stream with drops, because a drop advances seq with time;
    a clock step moves it for good. A running median (odd window) follows a clean step exactly
    and ignores lone bad stamps, so steps are read off the median and bad stamps off the
    distance to it. A step that arrivals share is a source that paused without numbering the
    pause: the host stopped receiving too. That is a gap, not a clock defect, and never corrected.
    """
    n = len(seq)
    empty = np.zeros(n, bool)
    if n < 3:
        return StampReview(nominal_period_s, 0.0, [], empty)
    per_step = np.diff(t_event) / np.maximum(np.diff(seq), 1)
    period = float(np.median(per_step)) if np.isfinite(per_step).any() else nominal_period_s
    if not period > 0:
        period = nominal_period_s
    grid = seq.astype(np.float64) * period
    residual = t_event - grid
    arrival_residual = t_arrival - grid
    w = cfg.persist_samples
    level = _running_median(residual, w)
    noise = _robust_sigma(residual - level)
    tolerance = max(cfg.min_step_fraction * period, cfg.noise_factor * noise)
    bad = np.abs(residual - level) > tolerance
    edges = np.flatnonzero(np.abs(np.diff(level)) > tolerance) + 1
    bounds = np.r_[0, edges, n]
    steps: list[ClockStep] = []
    for k, i in enumerate(edges):
        # The step is measured between medians of up to 10 windows of samples either side (trusted
        # stamps only, within the neighbouring steps): more samples than the running median shrink
        # the noise, and staying near the step keeps a period error from tilting the levels apart.
        reach = 10 * w
        before = slice(max(bounds[k], i - reach), i)
        after = slice(i, min(bounds[k + 2], i + reach))
        ok_b, ok_a = ~bad[before], ~bad[after]
        ok_b, ok_a = (ok_b if ok_b.any() else ~ok_b), (ok_a if ok_a.any() else ~ok_a)  # all bad: use all
        step = float(np.median(residual[after][ok_a]) - np.median(residual[before][ok_b]))
        arrival_step = float(np.median(arrival_residual[after]) - np.median(arrival_residual[before]))
        # Arrivals are stamped by the host: if they moved with the events, the source went quiet.
        pause = step > 0 and arrival_step > step / 2
        spread = 1.2533 * max(noise, 1e-7) * np.sqrt(1.0 / max(ok_b.sum(), 1) + 1.0 / max(ok_a.sum(), 1))
        steps.append(ClockStep(seq=int(seq[i]), t_s=float(t_event[i]), step_s=step, uncertainty_s=3.0 * spread,
                               kind="source_pause" if pause else "clock_jump"))
    return StampReview(period, tolerance, steps, bad)


def remove_clock_jumps(seq: np.ndarray, t_event: np.ndarray, steps: list[ClockStep]) -> tuple[np.ndarray, np.ndarray]:
    """Undo clock jumps (not pauses) on the stamps; return corrected times and the per-sample
    uncertainty the corrections add (bounds add up across successive jumps)."""
    t = t_event.astype(np.float64).copy()
    u = np.zeros(len(t))
    for step in steps:
        if step.kind != "clock_jump":
            continue
        later = seq >= step.seq
        t[later] -= step.step_s
        u[later] += step.uncertainty_s
    return t, u


# ----------------------------------------------------------------------------------------------
# Motion signals
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MotionSignal:
    """A non-negative motion magnitude sampled at times ``t`` (episode timeline)."""

    t: np.ndarray
    value: np.ndarray


def speed_signal(t: np.ndarray, values: np.ndarray, engaged: np.ndarray | None = None) -> MotionSignal:
    """Norm of the finite-difference velocity, at interval midpoints.

    ``engaged`` (per sample) zeroes intervals where the motion does not propagate (a teleop
    device with its clutch open moves without moving the robot).
    """
    values = np.asarray(values, np.float64).reshape(len(t), -1)
    dt = np.diff(t)
    ok = dt > 0
    step = np.linalg.norm(np.diff(values, axis=0), axis=1)
    speed = np.where(ok, step / np.where(ok, dt, 1.0), np.nan)
    if engaged is not None:
        speed = np.where(engaged[1:] & engaged[:-1], speed, 0.0)
    keep = ok & np.isfinite(speed)
    mid = 0.5 * (t[1:] + t[:-1])
    return MotionSignal(mid[keep], speed[keep])


def image_motion(frames: np.ndarray, seq: np.ndarray, t: np.ndarray,
                 rows: tuple[float, float] = (0.0, 1.0)) -> MotionSignal:
    """Frame-difference motion energy of consecutive delivered frames, per nominal frame step.

    ``frames`` are uint8 (F, H, W, 3) in seq order; ``rows`` keeps a band of the image (fractions
    of its height), e.g. to leave out gripper fingers that move in a wrist camera's view while
    the arm stands still. Frames are reduced to grey at half resolution: fine texture and
    compression noise carry no timing information. A gap of k frames is divided by k so that
    drops do not read as fast motion.
    """
    height = frames.shape[1]
    frames = frames[:, int(round(rows[0] * height)):int(round(rows[1] * height))]
    grey = frames.mean(axis=-1, dtype=np.float32)  # no float copy of the colour frames
    h, w = (grey.shape[1] // 2) * 2, (grey.shape[2] // 2) * 2
    grey = grey[:, :h, :w].reshape(len(grey), h // 2, 2, w // 2, 2).mean(axis=(2, 4))
    energy = np.abs(np.diff(grey, axis=0)).mean(axis=(1, 2)) / np.maximum(np.diff(seq), 1)
    return MotionSignal(0.5 * (t[1:] + t[:-1]), energy.astype(np.float64))


def compress(values: np.ndarray, floor_fraction: float) -> np.ndarray:
    """Log of the magnitude above a floor at a fraction of its 90th percentile.

    Image energy scales with depth and texture, not only with speed; on a log scale that
    gain becomes an additive offset the correlation ignores, and large moves stop dominating
    the peak. The floor keeps sensor and compression noise at rest from reading as motion.
    """
    finite = values[np.isfinite(values)]
    scale = float(np.percentile(finite, 90)) if finite.size else 0.0
    return np.log(values + floor_fraction * scale + 1e-12)


# ----------------------------------------------------------------------------------------------
# Cross-correlation with a jackknife uncertainty
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LagEstimate:
    lag_s: float            # the stream's motion trails the partner's by this much
    sigma_s: float          # standard error: delete-one-block jackknife + grid quantisation
    correlation: float      # Pearson correlation at the peak
    at_edge: bool           # peak on the search-window boundary: the true lag may lie outside
    overlap_s: float        # length of the common span the estimate rests on
    replicate_lags_s: list[float] = field(default_factory=list)


def _on_grid(signal: MotionSignal, grid: np.ndarray, max_span: float) -> np.ndarray:
    """Linear interpolation onto the grid, NaN outside the signal or across long gaps."""
    out = np.interp(grid, signal.t, signal.value, left=np.nan, right=np.nan)
    right = np.clip(np.searchsorted(signal.t, grid), 1, len(signal.t) - 1)
    gap = signal.t[right] - signal.t[right - 1]
    out[gap > max_span] = np.nan
    return out


def _peak(corr: np.ndarray, lags: np.ndarray, dt: float, select: np.ndarray | None = None) -> tuple[float, float, int]:
    """Sub-grid peak by a parabola through the maximum and its neighbours.

    ``select`` (same shape as ``corr``) picks the grid point instead of ``corr`` itself; the
    parabola is still fitted to ``corr`` there.
    """
    select = corr if select is None else select
    if not np.isfinite(select).any():
        return float("nan"), float("nan"), -1
    k = int(np.nanargmax(select))
    lag = float(lags[k] * dt)
    if 0 < k < len(corr) - 1 and np.all(np.isfinite(corr[k - 1:k + 2])):
        a, b, c = corr[k - 1], corr[k], corr[k + 1]
        denom = a - 2 * b + c
        if denom < 0 and b >= max(a, c):  # a selected point that is no local maximum stays on the grid
            lag += float(0.5 * (a - c) / denom * dt)
    return lag, float(corr[k]), k


@dataclass(frozen=True)
class Correlation:
    """Pearson correlation of two motion signals per lag (columns) and jackknife replicate (rows:
    row r leaves time block r out, the last row keeps everything)."""

    lags_s: np.ndarray      # (L,) lag of the stream behind the partner, search centre included
    corr: np.ndarray        # (blocks + 1, L); NaN where the overlap is too short
    grid_s: float
    overlap_s: float


def correlate(partner: MotionSignal, stream: MotionSignal, window_s: float, grid_s: float,
              blocks: int = 8, floor_fraction: float = 0.05, max_gap_s: float = 0.25,
              centre_s: float = 0.0) -> Correlation | None:
    """The correlation curves ``estimate_lag`` reads its peak from (see there); None when the signals
    share too little time to say anything."""
    lo = max(partner.t[0], stream.t[0]) if len(partner.t) and len(stream.t) else 0.0
    hi = min(partner.t[-1], stream.t[-1]) if len(partner.t) and len(stream.t) else 0.0
    if len(partner.t) < 4 or len(stream.t) < 4 or hi - lo < 4 * window_s:
        return None
    k_max = int(round(window_s / grid_s))
    grid = lo + np.arange(int((hi - lo) / grid_s)) * grid_s
    a = _on_grid(MotionSignal(partner.t, compress(partner.value, floor_fraction)), grid, max_gap_s)
    # The stream is read beyond the common span by up to the search window on either side, so
    # windows[i, j] is the stream at grid time i shifted by (j - k_max) steps.
    grid_b = lo + centre_s + (np.arange(len(grid) + 2 * k_max) - k_max) * grid_s
    b = _on_grid(MotionSignal(stream.t, compress(stream.value, floor_fraction)), grid_b, max_gap_s)
    windows = np.lib.stride_tricks.sliding_window_view(b, 2 * k_max + 1)
    valid_b = np.isfinite(windows)
    bw = np.where(valid_b, windows, 0.0)
    valid_a = np.isfinite(a)
    a0 = np.where(valid_a, a, 0.0)
    edges = np.linspace(0, len(grid), blocks + 1).astype(int)
    weights = np.ones((blocks + 1, len(grid)))
    for r in range(blocks):  # row r deletes block r; the last row keeps everything
        weights[r, edges[r]:edges[r + 1]] = 0.0
    weights *= valid_a
    vb = valid_b.astype(np.float64)

    def sums(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        # Small products: a plain loop beats a threaded BLAS, whose start-up on a busy host costs ~100x.
        return np.einsum("rn,nl->rl", rows, cols, optimize=False)

    # Per lag (column) and replicate (row): count and sums of the overlapping pairs.
    n = sums(weights, vb)
    sa = sums(weights * a0, vb)
    saa = sums(weights * a0 * a0, vb)
    sb = sums(weights, bw)
    sbb = sums(weights, bw * bw)
    sab = sums(weights * a0, bw)
    enough = n >= 0.5 * weights.sum(axis=1, keepdims=True)  # lags that keep most of the overlap
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = n * sab - sa * sb
        var = (n * saa - sa * sa) * (n * sbb - sb * sb)
        corr = np.where((var > 0) & enough, cov / np.sqrt(var), np.nan)
    lags = np.arange(-k_max, k_max + 1)
    return Correlation(lags_s=centre_s + lags * grid_s, corr=corr, grid_s=grid_s, overlap_s=float(hi - lo))


def peak_of(c: Correlation | None, lobe: Correlation | None = None) -> LagEstimate | None:
    """The lag of the highest correlation, sub-grid, with its jackknife spread.

    ``lobe`` (curves of another signal pair on the same grid of clock offsets) is added before
    the grid point is picked, in every replicate: a broad peak whose position is known only
    loosely then selects which lobe of a sharp but periodic one is meant. The lag is refined,
    and the correlation reported, from the sharp pair's curve alone.
    """
    if c is None:
        return None
    select = None if lobe is None else c.corr + lobe.corr
    steps = np.arange(len(c.lags_s))

    def lag_of(row: int) -> tuple[float, float, int]:
        return _peak(c.corr[row], steps, c.grid_s, None if select is None else select[row])

    lag, rho, k = lag_of(-1)
    if k < 0:
        return None
    replicates = np.array([lag_of(r)[0] for r in range(len(c.corr) - 1)]) + c.lags_s[0]
    replicates = replicates[np.isfinite(replicates)]
    jack = (len(replicates) - 1) / len(replicates) * np.sum((replicates - replicates.mean()) ** 2) \
        if len(replicates) > 1 else np.inf
    sigma = float(np.sqrt(jack + c.grid_s ** 2 / 12.0))
    return LagEstimate(lag_s=float(lag + c.lags_s[0]), sigma_s=sigma, correlation=rho,
                       at_edge=k in (0, len(steps) - 1), overlap_s=c.overlap_s,
                       replicate_lags_s=[float(x) for x in replicates])


def estimate_lag(partner: MotionSignal, stream: MotionSignal, window_s: float, grid_s: float,
                 blocks: int = 8, floor_fraction: float = 0.05, max_gap_s: float = 0.25,
                 centre_s: float = 0.0) -> LagEstimate | None:
    """How far ``stream``'s motion trails ``partner``'s, by normalised cross-correlation.

    Both signals are log-compressed, put on a common grid and correlated at every lag within
    +-``window_s`` (Pearson over the overlapping samples, so the shrinking overlap at large lags
    does not bias the peak). The uncertainty comes from deleting one of ``blocks`` contiguous
    time blocks at a time and re-finding the peak: a peak carried by one burst of motion, or
    ambiguous between two lags, shows up as a large spread. Returns None when the signals share
    too little time to say anything. ``centre_s`` centres the search window on a lag already known
    roughly (a coarser pair's estimate), so a signal with sharp but periodic peaks is searched
    only in the lobe that estimate points to.
    """
    return peak_of(correlate(partner, stream, window_s, grid_s, blocks, floor_fraction, max_gap_s, centre_s))


# ----------------------------------------------------------------------------------------------
# From pairwise lags to per-stream corrections
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SyncRule:
    """How a pairwise estimate becomes a correction (see ``decide``)."""

    min_correlation: float
    significance_z: float
    max_sigma_s: float = np.inf

    def conclusive(self, estimate: LagEstimate | None) -> bool:
        """A clear peak, inside the search window, stable over the episode (see ``decide``)."""
        return (estimate is not None and estimate.correlation >= self.min_correlation and not estimate.at_edge
                and estimate.sigma_s <= self.max_sigma_s)


@dataclass(frozen=True)
class PairResult:
    stream: str
    partner: str
    status: str                 # applied | not_significant | inconclusive | unavailable
    estimate_s: float | None    # stream clock vs partner clock (lag minus the expected delay)
    sigma_s: float | None
    correlation: float | None
    threshold_s: float | None   # |estimate| had to exceed this to be applied
    correction_s: float         # total correction of the stream's stamps (partner's + own)
    uncertainty_s: float        # bound on the stream's remaining clock error
    reason: str


def decide(stream: str, partner: str, estimate: LagEstimate | None, expected_lag_s: float, lag_tolerance_s: float,
           resolution_s: float, probe_uncertainty_s: float, partner_correction_s: float,
           partner_uncertainty_s: float, rule: SyncRule, why_unavailable: str = "") -> PairResult:
    """Apply an offset only where the evidence clearly contradicts the sync probe.

    The stream's offset against its partner is ``lag - expected_lag``. It is applied when
    (1) the correlation peak is clear (``min_correlation``), inside the search window and stable
    over the episode (jackknife sigma within ``max_sigma_s``: a clock offset is constant, so a
    peak that moves when one block of time is left out is chance alignment of a few moves), and
    (2) its magnitude exceeds every source of doubt: ``z`` jackknife sigmas plus the tolerance of
    the expected delay, half the coarser sample period of the pair (finer shifts are below what
    the signals resolve), and the probe's own uncertainty bound (the probe may be right).
    Otherwise the probe's estimate stands and the stream follows its partner's correction, so a
    partner corrected for a step of its own does not leave its followers behind.
    """
    if estimate is None:
        return PairResult(stream, partner, "unavailable", None, None, None, None, 0.0, probe_uncertainty_s,
                          why_unavailable or "no common motion span")
    offset = estimate.lag_s - expected_lag_s
    base = dict(stream=stream, partner=partner, estimate_s=offset, sigma_s=estimate.sigma_s,
                correlation=estimate.correlation)
    if not rule.conclusive(estimate):
        if estimate.correlation < rule.min_correlation:
            why = f"peak correlation {estimate.correlation:.2f} < {rule.min_correlation}"
        elif estimate.at_edge:
            why = "peak at the edge of the search window"
        else:
            why = f"peak moves by {estimate.sigma_s * 1e3:.0f} ms (sigma) across the episode"
        return PairResult(**base, status="inconclusive", threshold_s=None, correction_s=0.0,
                          uncertainty_s=probe_uncertainty_s, reason=why)
    threshold = max(rule.significance_z * estimate.sigma_s + lag_tolerance_s, resolution_s, probe_uncertainty_s)
    bound = rule.significance_z * estimate.sigma_s + lag_tolerance_s + partner_uncertainty_s
    if abs(offset) > threshold:
        return PairResult(**base, status="applied", threshold_s=threshold, correction_s=partner_correction_s + offset,
                          uncertainty_s=bound,
                          reason=f"offset {offset * 1e3:+.1f} ms beyond {threshold * 1e3:.1f} ms")
    followed = partner_correction_s != 0.0
    return PairResult(**base, status="not_significant", threshold_s=threshold, correction_s=partner_correction_s,
                      uncertainty_s=max(bound, probe_uncertainty_s) if followed else probe_uncertainty_s,
                      reason=f"offset {offset * 1e3:+.1f} ms within {threshold * 1e3:.1f} ms"
                             + ("; follows its partner's correction" if followed else "; the probe stands"))

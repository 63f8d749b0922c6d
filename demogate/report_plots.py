"""Figures of the release report: one timeline per episode and one calibration-drift plot per camera.

The data behind each figure is built by a pure function (:func:`episode_timeline`, :func:`drift_series`)
from the aligned table and the raw episode record, so what a figure shows can be tested without pixels;
the drawing functions only lay that data out. Every timeline panel shares one axis: episode time (s), the
aligned master timeline (``t``), onto which authority transitions and safety events (host clock) are
mapped by subtracting the episode's ``t_start``, exactly as convert places them on frames.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import matplotlib
import numpy as np

matplotlib.use("Agg")  # no display on the machines that render reports
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from demogate.io import column_array  # noqa: E402
from schemas.aligned import MASK_KINDS, AlignedEpisode  # noqa: E402
from schemas.calibration import CalibrationRegistry  # noqa: E402
from schemas.common import AuthorityState  # noqa: E402

# One colour per authority state, fixed so that the same state reads the same in every figure.
AUTHORITY_COLOURS = {
    AuthorityState.HUMAN_DEMO: "#9ecae1", AuthorityState.POLICY_AUTONOMOUS: "#a1d99b",
    AuthorityState.INTERVENTION_REQUESTED: "#fdd0a2", AuthorityState.HUMAN_RECOVERY: "#fd8d3c",
    AuthorityState.HUMAN_CORRECTION: "#e6550d", AuthorityState.RETURN_PENDING: "#bcbddc",
    AuthorityState.SAFE_HOLD: "#fee391", AuthorityState.PROTECTIVE_STOP: "#de2d26",
    AuthorityState.EPISODE_TERMINATED: "#636363", AuthorityState.RESET_IN_PROGRESS: "#d9d9d9",
}
MASK_COLOURS = {"pad": "#969696", "missing": "#de2d26", "repeated": "#3182bd", "interpolated": "#a1d99b",
                "stale": "#fd8d3c"}
EVENT_COLOUR = "#a50f15"
DPI = 100


@dataclass(frozen=True)
class AuthoritySpan:
    state: str
    t0: float
    t1: float


@dataclass(frozen=True)
class TimelineEvent:
    kind: str
    code: str
    t: float


@dataclass
class EpisodeTimeline:
    """What one episode's timeline figure shows, on episode time (s)."""

    episode_uuid: str
    title: str
    t: np.ndarray
    joint_names: list[str]
    joint_measured: np.ndarray
    joint_sent: np.ndarray
    raw_axes: np.ndarray
    raw_axis_names: list[str]
    raw_unit: str
    mapped_minus_sent: np.ndarray = field(metadata={"unit": "rad"})
    projected: np.ndarray
    gripper_mapped: np.ndarray
    gripper_sent: np.ndarray
    gripper_width: np.ndarray
    authority: list[AuthoritySpan]
    authority_unknown: bool
    events: list[TimelineEvent]
    events_unknown: bool
    masks: list[tuple[str, str, np.ndarray]] = field(
        metadata={"doc": "(stream, mask kind, per-frame flags) for every mask that is set at least once"})
    clear_masks: list[str] = field(metadata={"doc": "streams none of whose masks is ever set"})


def _values(table, name: str, file, width: int | None = None) -> np.ndarray:
    """A value column as (frames, width) floats; a stream the raw store lacks keeps NaN columns."""
    if name not in table.column_names:
        return np.full((table.num_rows, width or 1), np.nan)
    values = np.asarray(column_array(table, name, file), dtype=float)
    return values.reshape(len(values), -1)


def episode_timeline(table, aligned: AlignedEpisode, record, title: str, file="<aligned table>") -> EpisodeTimeline:
    """The panel data of one episode from its aligned table (``data/aligned/episodes/<uuid>.parquet``), its
    aligned index entry and its raw :class:`EpisodeRecord`; reads nothing else and changes nothing."""
    t = np.asarray(column_array(table, "t", file), dtype=float)
    t_end = float(record.t_end - record.t_start)
    raw_spec = next((s for s in record.streams if s.name == "teleop.raw"), None)
    axes_spec = raw_spec.columns.get("axes") if raw_spec else None
    dof = record.dof or len(record.joint_names) or 1
    mapped = _values(table, "action.mapped.joint_target", file, dof)
    sent = _values(table, "action.sent.joint_target", file, dof)
    delta = _values(table, "action.sent.projection_delta", file, dof)
    measured = _values(table, "joint_state.position", file, dof)

    transitions = sorted(record.authority_transitions or [], key=lambda tr: tr.t_event)
    spans = []
    for i, tr in enumerate(transitions):
        t0 = tr.t_event - record.t_start
        t1 = transitions[i + 1].t_event - record.t_start if i + 1 < len(transitions) else max(t_end, t0)
        spans.append(AuthoritySpan(str(tr.to_state.value), float(t0), float(t1)))
    events = [TimelineEvent(str(e.kind.value), e.code, float(e.t_event - record.t_start))
              for e in sorted(record.safety_events or [], key=lambda e: e.t_event)]

    masks, clear = [], []
    for stream in aligned.streams:
        if stream.method == "master":
            continue
        set_here = []
        for kind in MASK_KINDS:
            name = f"{stream.stream}.mask.{kind}"
            if name in table.column_names:
                flags = np.asarray(column_array(table, name, file), dtype=bool).reshape(-1)
                if flags.any():
                    set_here.append((stream.stream, kind, flags))
        masks.extend(set_here)
        if not set_here:
            clear.append(stream.stream)
    for stream in aligned.missing_streams:  # declared, never recorded: all frames missing
        masks.append((stream, "missing", np.ones(len(t), bool)))

    return EpisodeTimeline(
        episode_uuid=aligned.episode_uuid, title=title, t=t,
        joint_names=list(record.joint_names) or [f"joint {j}" for j in range(measured.shape[1])],
        joint_measured=measured, joint_sent=sent,
        raw_axes=_values(table, "teleop.raw.axes", file, axes_spec.width if axes_spec else 1),
        raw_axis_names=list(axes_spec.names or []) if axes_spec else [],
        raw_unit=axes_spec.unit if axes_spec else "unknown",
        mapped_minus_sent=np.linalg.norm(mapped - sent, axis=1),
        projected=np.any(np.abs(np.nan_to_num(delta)) > 0, axis=1),
        gripper_mapped=_values(table, "action.mapped.gripper_target", file)[:, 0],
        gripper_sent=_values(table, "action.sent.gripper_target", file)[:, 0],
        gripper_width=_values(table, "gripper_state.width", file)[:, 0],
        authority=spans, authority_unknown=record.authority_transitions is None, events=events,
        events_unknown=record.safety_events is None, masks=masks, clear_masks=clear)


def _not_recorded(ax, *values: np.ndarray, what: str) -> bool:
    """Say so on the panel where the aligned table holds no value for it (e.g. an imported source that names
    its streams otherwise): an empty panel must never read as a flat signal."""
    if any(np.isfinite(v).any() for v in values):
        return False
    ax.text(0.5, 0.5, f"not recorded: {what}", transform=ax.transAxes, ha="center", va="center", fontsize=8,
            color=EVENT_COLOUR)
    return True


def timeline_figure(tl: EpisodeTimeline) -> Figure:
    """Six panels on one time axis: joints measured vs sent, operator device (raw), what the safety
    projection removed (mapped vs sent), gripper, authority band with safety events, masks raster."""
    mask_rows = max(len(tl.masks), 1)
    ratios = [2.4, 1.3, 1.0, 1.1, 0.55, 0.35 + 0.22 * mask_rows]
    fig, axes = plt.subplots(len(ratios), 1, sharex=True, figsize=(11, sum(ratios) * 0.95 + 0.9), dpi=DPI,
                             gridspec_kw={"height_ratios": ratios, "hspace": 0.12})
    ax_joint, ax_raw, ax_proj, ax_grip, ax_auth, ax_mask = axes
    fig.suptitle(tl.title, fontsize=10, x=0.01, ha="left")
    colours = plt.get_cmap("tab10")
    for j, name in enumerate(tl.joint_names[: tl.joint_measured.shape[1]]):
        ax_joint.plot(tl.t, tl.joint_measured[:, j], color=colours(j), lw=1.2, label=name)
        ax_joint.plot(tl.t, tl.joint_sent[:, j], color=colours(j), lw=1.0, ls="--")
    ax_joint.set_ylabel("joint (rad)\nsolid measured\ndashed sent", fontsize=8)
    ax_joint.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)

    for k in range(tl.raw_axes.shape[1]):
        label = tl.raw_axis_names[k] if k < len(tl.raw_axis_names) else f"axis {k}"
        ax_raw.plot(tl.t, tl.raw_axes[:, k], color=colours(k), lw=1.0, label=label)
    ax_raw.set_ylabel(f"operator device\nraw ({tl.raw_unit})", fontsize=8)
    ax_raw.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)

    # Mapped and sent joint targets overlap to within a line width except where the safety projection acted,
    # so their difference (and the frames the projection changed) is what shows mapped -> sent legibly; the
    # raw device axes above are the operator's intent in the device's own units and frame.
    ax_proj.plot(tl.t, tl.mapped_minus_sent, color="#6a51a3", lw=1.0, label="|mapped − sent|")
    if tl.projected.any():
        ax_proj.fill_between(tl.t, 0, 1, where=tl.projected, transform=ax_proj.get_xaxis_transform(),
                             color="#fdae6b", alpha=0.5, step="mid", label="projected frames")
    _not_recorded(ax_joint, tl.joint_measured, tl.joint_sent, what="joint_state.position, action.sent.joint_target")
    _not_recorded(ax_raw, tl.raw_axes, what="teleop.raw.axes")
    _not_recorded(ax_grip, tl.gripper_mapped, tl.gripper_sent, tl.gripper_width,
                  what="gripper targets and gripper_state.width")
    if (not _not_recorded(ax_proj, tl.mapped_minus_sent, what="action.mapped and action.sent joint targets")
            and not np.nan_to_num(tl.mapped_minus_sent).any()):
        ax_proj.text(0.5, 0.5, "the safety projection changed no command: sent = mapped", transform=ax_proj.transAxes,
                     ha="center", va="center", fontsize=8, color="#6a51a3")
    ax_proj.set_ylabel("safety projection\njoint target (rad)", fontsize=8)
    ax_proj.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)

    ax_grip.plot(tl.t, tl.gripper_mapped, color="#9e9ac8", lw=1.0, ls=":", label="target mapped")
    ax_grip.plot(tl.t, tl.gripper_sent, color="#54278f", lw=1.2, ls="--", label="target sent")
    ax_grip.set_ylabel("gripper target\n(closed fraction)", fontsize=8)
    ax_width = ax_grip.twinx()
    ax_width.plot(tl.t, tl.gripper_width * 1e3, color="#238b45", lw=1.2, label="width measured")
    ax_width.set_ylabel("width (mm)", fontsize=8, color="#238b45")
    handles = ax_grip.get_legend_handles_labels()[0] + ax_width.get_legend_handles_labels()[0]
    ax_grip.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.06, 1.0), fontsize=7, frameon=False)

    duration = max((tl.t[-1] - tl.t[0]) if len(tl.t) else 0.0, 1e-9)
    shown = {}
    for span in tl.authority:
        shown[span.state] = ax_auth.axvspan(span.t0, span.t1, color=AUTHORITY_COLOURS.get(span.state, "#ffffff"))
        # A short state's name would overprint its neighbours': it is named in the legend only.
        if span.t1 - span.t0 > 0.12 * duration:
            ax_auth.text((span.t0 + span.t1) / 2, 0.5, span.state, ha="center", va="center", fontsize=7,
                         clip_on=True)
    if shown:
        ax_auth.legend(list(shown.values()), list(shown), loc="upper left", bbox_to_anchor=(1.0, 1.3), fontsize=6,
                       frameon=False, handlelength=1.0, labelspacing=0.2)
    ax_auth.set_yticks([])
    ax_auth.set_ylabel("authority", fontsize=8)
    unknown = [what for what, flag in (("authority", tl.authority_unknown), ("safety events", tl.events_unknown))
               if flag]
    if unknown:
        ax_auth.text(0.99, 0.5, f"{' and '.join(unknown)}: unknown (not recorded by the source)",
                     transform=ax_auth.transAxes, ha="right", va="center", fontsize=7, color=EVENT_COLOUR)
    for event in tl.events:
        for ax in axes:
            ax.axvline(event.t, color=EVENT_COLOUR, lw=1.2, ls="-" if ax is ax_auth else ":")
        ax_auth.annotate(f"{event.kind}: {event.code}", xy=(event.t, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(2, 2), textcoords="offset points", fontsize=7, color=EVENT_COLOUR,
                         rotation=0, va="bottom")

    if tl.masks:
        codes = np.zeros((len(tl.masks), len(tl.t)), int)
        for row, (_stream, kind, flags) in enumerate(tl.masks):
            codes[row, flags] = MASK_KINDS.index(kind) + 1
        cmap = ListedColormap(["#ffffff"] + [MASK_COLOURS[k] for k in MASK_KINDS])
        half = (tl.t[1] - tl.t[0]) / 2 if len(tl.t) > 1 else 0.5
        ax_mask.imshow(codes, aspect="auto", interpolation="nearest", cmap=cmap, vmin=0, vmax=len(MASK_KINDS),
                       extent=(tl.t[0] - half, tl.t[-1] + half, len(tl.masks) - 0.5, -0.5))
        ax_mask.set_yticks(range(len(tl.masks)), [f"{s} {k}" for s, k, _ in tl.masks], fontsize=6)
    else:
        ax_mask.set_yticks([])
        ax_mask.text(0.5, 0.5, "no mask set on any stream", transform=ax_mask.transAxes, ha="center", va="center",
                     fontsize=8)
    if tl.clear_masks:
        ax_mask.set_title("never masked: " + ", ".join(tl.clear_masks), fontsize=7, loc="right", pad=2)
    ax_mask.set_ylabel("masks", fontsize=8)
    ax_mask.set_xlabel("episode time (s)", fontsize=8)
    for ax in axes:
        ax.tick_params(labelsize=7)
        ax.grid(axis="x", color="#dddddd", lw=0.5)
    if len(tl.t):
        ax_mask.set_xlim(min(tl.t[0], *(s.t0 for s in tl.authority)) if tl.authority else tl.t[0],
                         max(tl.t[-1], *(s.t1 for s in tl.authority)) if tl.authority else tl.t[-1])
    fig.subplots_adjust(left=0.14, right=0.85, top=0.95, bottom=0.05)
    return fig


@dataclass(frozen=True)
class DriftPoint:
    block_id: str
    purpose: str
    t_min: float
    rms_px: float | None
    moved_mm: float | None
    rotated_deg: float | None
    passed: bool


@dataclass
class DriftSeries:
    """One camera's probes and drift trends over the session, time in minutes of the host clock."""

    camera: str
    points: list[DriftPoint]
    threshold_px: float
    threshold_mm: float
    trends: list[tuple[str, float, float, float | None, float | None]] = field(
        metadata={"doc": "(block, t_open min, t_close min, translation rate mm/min, threshold crossing min)"})
    episode_starts: list[tuple[float, bool]] = field(metadata={"doc": "(start min, quarantined by drift)"})


def drift_series(registry: CalibrationRegistry, episode_starts: dict[str, float]) -> list[DriftSeries]:
    """Per camera: probe residuals and camera motion against the epoch, the linear trend between each block's
    opening and closing probes, where it crossed its limit, and the episodes on the same time axis
    (``episode_starts``: uuid -> host start time, s)."""
    quarantined = {u for d in registry.drift for u in d.quarantined_episodes}
    out = []
    for camera in sorted({p.camera for p in registry.probes}):
        probes = sorted((p for p in registry.probes if p.camera == camera), key=lambda p: p.t_host)
        points = [DriftPoint(p.block_id, p.purpose, p.t_host / 60, p.reprojection_rms_px, p.translation_delta_mm,
                             p.rotation_delta_deg, p.passed) for p in probes]
        trends = [(d.block_id, d.t_open / 60, d.t_close / 60, d.translation_rate_mm_per_min,
                   None if d.t_threshold_crossing is None else d.t_threshold_crossing / 60)
                  for d in registry.drift if d.camera == camera]
        out.append(DriftSeries(camera, points, probes[0].threshold_px, probes[0].threshold_mm, trends,
                               sorted((t / 60, u in quarantined) for u, t in episode_starts.items())))
    return out


def drift_figure(series: DriftSeries) -> Figure:
    fig, (ax_px, ax_mm) = plt.subplots(2, 1, sharex=True, figsize=(11, 4.2), dpi=DPI,
                                       gridspec_kw={"hspace": 0.1})
    fig.suptitle(f"camera.{series.camera}: drift probes against the block's epoch", fontsize=10, x=0.01, ha="left")
    for ax, attr, threshold, label in ((ax_px, "rms_px", series.threshold_px, "reprojection RMS (px)"),
                                       (ax_mm, "moved_mm", series.threshold_mm, "camera moved (mm)")):
        for block in dict.fromkeys(p.block_id for p in series.points):
            pts = [p for p in series.points if p.block_id == block and getattr(p, attr) is not None]
            ax.plot([p.t_min for p in pts], [getattr(p, attr) for p in pts], color="#3182bd", lw=1.0, marker="o",
                    ms=4)
            for p in pts:
                if not p.passed:
                    ax.plot(p.t_min, getattr(p, attr), marker="x", color=EVENT_COLOUR, ms=8, mew=2)
        for p in series.points:
            if getattr(p, attr) is None:
                ax.annotate("board not found", xy=(p.t_min, 0), fontsize=6, color=EVENT_COLOUR, rotation=90)
        ax.axhline(threshold, color=EVENT_COLOUR, lw=1.0, ls="--", label=f"threshold {threshold:g}")
        ax.set_ylabel(label, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(loc="upper left", fontsize=7, frameon=False)
    for _block, t_open, t_close, _rate, crossing in series.trends:
        ax_mm.axvspan(t_open, t_close, color="#f0f0f0", zorder=0)
        if crossing is not None:
            for ax in (ax_px, ax_mm):
                ax.axvline(crossing, color=EVENT_COLOUR, lw=1.5)
            ax_mm.annotate("limit crossed", xy=(crossing, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -10),
                           textcoords="offset points", fontsize=7, color=EVENT_COLOUR)
    for start, bad in series.episode_starts:
        ax_mm.plot(start, 0, marker="|", ms=10, color=EVENT_COLOUR if bad else "#636363", clip_on=False)
    ax_mm.set_xlabel("session time (min); ticks: episode starts (red: quarantined by drift); grey: blocks",
                     fontsize=8)
    ax_mm.set_ylim(bottom=0)
    ax_px.set_ylim(bottom=0)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.9, bottom=0.13)
    return fig


def png_bytes(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    plt.close(fig)
    return buffer.getvalue()

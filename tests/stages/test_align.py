"""align against capture_sim's ground truth: clock offsets, clock jumps, stream health and masks.

Two runs are measured. The clean tiny run (the session fixture) must estimate ~0 everywhere and
raise nothing. The fault run records the tiny plan over a congested camera link (drops, bursts,
duplicates, late frames) with seed 002's 333 ms encoder delay on the scene camera, a 50 ms delay
on the teleop device clock, and one injected fault class per place (see FAULTS). Align never
reads the truth; these tests compare its output with it frame by frame.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from demogate.clocks import episode_times
from demogate.errors import InputError
from demogate.io import column_array, read_model, read_table
from demogate.rawstore import RawStore
from demogate.stage import load_params
from schemas.aligned import MASK_KINDS, AlignedIndex
from demogate.timeline import resample_frame_hold, resample_hold, resample_linear, slerp_on
from stages.align import AlignParams, prepare_stream, resample_episode, stream_columns, synchronise_clocks
from tests.helpers import compose_params, copy_project, run_stage

SCENE_DELAY_S = 0.333   # seed 002: the encoder stamps frames a third of a second after the shutter
DEVICE_DELAY_S = 0.05   # a smaller one, on another stream's clock
FAULTS = [
    {"kind": "frozen", "episode": 0, "stream": "gripper_state", "field": "width", "at_s": 5.0, "duration_s": 2.0},
    {"kind": "frame_drop", "episode": 0, "stream": "force", "at_s": 3.0, "duration_s": 0.3},
    {"kind": "clock_jump", "episode": 1, "stream": "joint_state", "at_s": 6.0, "shift_s": 0.25},
    {"kind": "timestamp_duplicate", "episode": 1, "stream": "force", "at_s": 7.0, "duration_s": 0.1},
    {"kind": "missing_modality", "episode": 2, "stream": "camera.scene"},
    {"kind": "reorder", "episode": 2, "stream": "action.sent", "at_s": 3.0, "duration_s": 0.5},
    {"kind": "frame_drop", "episode": 3, "stream": "camera.scene", "at_s": 4.0, "duration_s": 0.6},
    {"kind": "clock_jump", "episode": 3, "stream": "camera.scene", "at_s": 7.0, "shift_s": -0.15},
    {"kind": "frozen", "episode": 3, "stream": "joint_state", "field": "position", "at_s": 8.0, "duration_s": 0.5},
    # Constant stamp delays on one stream each, beside the two clock delays of every episode.
    {"kind": "clock_offset", "episode": 2, "stream": "joint_state", "shift_s": 0.1},
    {"kind": "clock_offset", "episode": 1, "stream": "gripper_state", "shift_s": 0.12},
    {"kind": "clock_offset", "episode": 3, "stream": "force", "shift_s": 0.08},
]
FRAME_S = 1.0 / 30.0  # the accuracy asked of an applied offset: one frame period at 30 fps (33 ms)


@pytest.fixture(scope="module")
def fault_project(tmp_path_factory) -> Path:
    project = copy_project(tmp_path_factory.mktemp("align_faults") / "project")
    compose_params(project, ["experiment=tiny", "capture/camera_regime=congested",
                             f"+capture.clocks.camera_scene.unmodelled_offset_s={SCENE_DELAY_S}",
                             f"+capture.clocks.device.unmodelled_offset_s={DEVICE_DELAY_S}"])
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["capture"]["faults"] = FAULTS
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    for stage in ("capture_sim", "ingest", "calibrate", "align"):
        run_stage(project, stage)
    return project


# ------------------------------------------------------------------------------------- helpers


class Run:
    """One project's aligned output beside its ground truth."""

    def __init__(self, project: Path):
        self.project = project
        self.index = read_model(project / "data/aligned/index.json", AlignedIndex)
        self.store = RawStore(project / "data/raw_store")

    def truth(self, uuid: str) -> dict:
        return json.loads((self.project / f"data/capture_truth/{uuid}.json").read_text())

    def table(self, episode):
        return read_table(self.project / "data/aligned/episodes" / episode.file)

    def raw(self, uuid: str, stream: str):
        record = self.store.record(uuid)
        spec = record.stream(stream)
        table = read_table(self.store.path(uuid, spec.file))
        return table, episode_times(record, column_array(table, "t_event"), spec.clock_domain)

    def injections(self, kind: str):
        for episode in self.index.episodes:
            for inj in self.truth(episode.episode_uuid)["injections"]:
                if inj["kind"] == kind:
                    yield episode, inj


def score(detected: set, truth: set) -> tuple[int, int, int]:
    return len(detected & truth), len(detected - truth), len(truth - detected)


def interior(dropped: list[int], delivered_last: int) -> set[int]:
    """Drops before the last delivered frame: later ones leave no gap in seq to see."""
    return {s for s in dropped if s < delivered_last}


# ------------------------------------------------------------------------------------- clean run


def test_aligned_episodes_carry_values_ages_and_five_masks(tiny_project):
    index = read_model(tiny_project / "data/aligned/index.json", AlignedIndex)
    assert index.master_stream == "camera.wrist"
    table = read_table(tiny_project / "data/aligned/episodes" / index.episodes[0].file)
    t = column_array(table, "t")
    assert np.all(np.diff(t) > 0)
    for stream in ("joint_state", "gripper_state", "action.sent", "camera.scene"):
        for kind in MASK_KINDS:
            assert f"{stream}.mask.{kind}" in table.column_names
        age = column_array(table, f"{stream}.age")
        assert np.nanmax(np.abs(age)) < 0.3
    assert column_array(table, "joint_state.mask.interpolated").any()
    assert not column_array(table, "joint_state.mask.missing").any()
    assert index.episodes[0].calibration_epochs


def test_clean_episodes_estimate_no_offset_and_find_no_clock_defect(tiny_project):
    run = Run(tiny_project)
    refined = 0
    for episode in run.index.episodes:
        for s in episode.streams:
            assert s.clock.status in ("reference", "not_significant", "not_estimated", "inconclusive"), s.clock
            assert s.clock.correction_s == 0.0, s.stream
            h = s.health
            assert h.clock_steps == [] and h.stuck_stamps == 0 and h.bad_stamps == 0, s.stream
            assert h.duplicates == 0 and h.reorders == 0 and h.arrived_before_event == 0, s.stream
        # The estimates themselves sit near zero: well inside a frame for the scene camera, inside a
        # sample for the device.
        assert abs(episode.stream("camera.scene").clock.estimate_s) < 0.025
        assert abs(episode.stream("teleop.raw").clock.estimate_s) < 0.005
        # The controller: within a few ms where joint effort refined it, within the TCP tolerance elsewhere.
        js = episode.stream("joint_state").clock
        assert abs(js.estimate_s) < (0.005 if "refined" in js.reason else 0.030), js
        refined += "refined" in js.reason
        # The F/T sensor: near zero where its evidence is clear; elsewhere its probe's bound, and why.
        force = episode.stream("force").clock
        if force.status == "not_significant":
            assert abs(force.estimate_s) < 0.003, force
        else:
            assert force.status == "inconclusive" and force.reason, force
            assert force.uncertainty_s == force.probe_uncertainty_s
    assert refined >= len(run.index.episodes) // 2


def synchronised(project: Path, uuid: str, stream: str | None = None, delay_s: float = 0.0) -> dict:
    """Align's clock synchronisation of one recorded episode, ``stream``'s stamps delayed by ``delay_s``
    first (what capture_sim's clock_offset fault does to a whole episode)."""
    cfg = load_params(AlignParams, project / "params.yaml").align
    store = RawStore(project / "data/raw_store")
    record, entry = store.record(uuid), store.entry(uuid)
    streams = {spec.name: prepare_stream(record, spec, store.path(uuid, spec.file), cfg, False)
               for spec in record.streams if spec.file in entry.files}
    if stream is not None:
        streams[stream].t = streams[stream].t + delay_s
    synchronise_clocks(streams, record, store, uuid, cfg.clock_sync)
    return streams


def test_an_episode_resampled_in_one_call_equals_each_stream_resampled_alone(tiny_project):
    """align's one call per episode, cut into named columns, gives what the library's single-stream
    calls give on the corrected stamps; a correction or new stamps set later are the ones used."""
    run = Run(tiny_project)
    uuid = run.index.episodes[0].episode_uuid
    streams = synchronised(tiny_project, uuid, "gripper_state", 0.12)
    master = streams.pop(load_params(AlignParams, tiny_project / "params.yaml").align.master)
    t = master.t_corrected[5:-5]
    for name, change in (("joint_state", "correction_s"), ("force", "t")):
        moved = streams[name]
        before = moved.t_corrected.copy()  # read (and kept) before the change
        if change == "t":
            moved.t = moved.t + 0.003
        else:
            moved.correction_s = moved.correction_s + 0.004
        np.testing.assert_array_equal(moved.t_corrected, moved.t - moved.correction_s)
        assert not np.array_equal(moved.t_corrected, before), name
    present = list(streams.values())
    resampled, computed = resample_episode(present, t)
    for k, s in enumerate(present):
        columns = stream_columns(s, resampled.block(k), computed[k])
        stamps = s.t - s.correction_s
        if s.method == "frame_hold":
            alone = resample_frame_hold(stamps, t, 0.5 * s.period_s)
            np.testing.assert_array_equal(columns["frame_index"],
                                          np.where(alone.pad, -1, s.frame_index[np.maximum(alone.index, 0)]))
        else:
            values = s.float_values
            alone = (resample_linear if s.method == "linear" else resample_hold)(stamps, values, t)
            assert list(columns) == [f for f, _ in s.float_fields], s.spec.name
            for f, cols in s.float_slices.items():
                want = (slerp_on(alone, values[:, cols]) if s.method == "linear" and f in s.rotation_fields
                        else alone.values[:, cols])
                np.testing.assert_array_equal(columns[f], want, err_msg=f"{s.spec.name}.{f}")
        np.testing.assert_array_equal(resampled.stream(k).age, alone.age, err_msg=s.spec.name)
        np.testing.assert_array_equal(resampled.stream(k).index, alone.index, err_msg=s.spec.name)


# (stream, delay, how many of the tiny run's episodes must apply it). Below that count the evidence may
# be too weak, and then nothing may be applied: the probe stands, with its bound and the reason.
DELAYS = [
    ("joint_state", -0.06, 3), ("joint_state", 0.1, 4), ("force", -0.05, 2), ("force", 0.08, 2),
    ("gripper_state", 0.12, 4), ("teleop.raw", -0.04, 4), ("camera.scene", -0.2, 4), ("camera.wrist", 0.1, 4),
]


@pytest.mark.parametrize("stream,delay_s,at_least", DELAYS)
def test_a_delay_on_each_stream_kind_is_estimated_within_a_frame_or_not_applied(tiny_project, monkeypatch,
                                                                                 stream, delay_s, at_least):
    monkeypatch.chdir(tiny_project)
    applied, errors = 0, []
    for uuid in RawStore(tiny_project / "data/raw_store").episode_uuids:
        clock = synchronised(tiny_project, uuid, stream, delay_s)[stream].clock
        if clock.status == "applied":
            applied += 1
            errors.append(clock.correction_s - delay_s)
            assert abs(clock.correction_s - delay_s) < FRAME_S, clock
        else:
            assert clock.status in ("inconclusive", "not_significant") and clock.reason, clock
            assert abs(clock.correction_s) < FRAME_S  # its partner's (uncorrected) clock, never a guess
    print(f"{stream} delayed {delay_s * 1e3:+.0f} ms: applied in {applied} episodes, errors ms "
          f"{np.round(np.array(errors) * 1e3, 1).tolist()}")
    assert applied >= at_least


def test_clean_masks_flag_exactly_the_scene_frames_the_link_dropped(tiny_project):
    run = Run(tiny_project)
    for episode in run.index.episodes:
        table = run.table(episode)
        truth = run.truth(episode.episode_uuid)["cameras"]["scene"]
        instant = column_array(table, "camera.wrist.seq")  # both cameras expose at the same instants
        expected = np.isin(instant, truth["dropped_seq"])
        assert np.array_equal(column_array(table, "camera.scene.mask.repeated"), expected)
        for stream in ("joint_state", "gripper_state", "force", "action.sent", "action.mapped", "teleop.raw"):
            for kind in ("missing", "repeated", "pad"):
                assert not column_array(table, f"{stream}.mask.{kind}").any(), (stream, kind)


def test_uncertainty_is_the_sum_of_its_three_terms_with_their_sources(tiny_project):
    run = Run(tiny_project)
    episode = run.index.episodes[0]
    table = run.table(episode)
    for s in episode.streams[1:]:
        parts = [column_array(table, f"{s.stream}.u_{term}") for term in ("clock", "exposure", "transport")]
        np.testing.assert_allclose(column_array(table, f"{s.stream}.u"), sum(parts))
        assert set(s.uncertainty) == {"clock", "exposure", "transport"}
        assert all(term.source for term in s.uncertainty.values())
        # Source-stamped streams carry no transport term; the clock term covers both clocks' probes.
        assert s.uncertainty["transport"].kind == "none" and np.all(parts[2] == 0)
        master_probe = episode.streams[0].clock.probe_uncertainty_s
        assert np.allclose(parts[0], s.clock.probe_uncertainty_s + master_probe)
    exposure = column_array(table, "camera.scene.u_exposure")
    assert np.allclose(exposure, 0.008)  # half of each 8 ms exposure, scene frame and wrist frame


def test_summary_carries_stream_health_scalars(tiny_project):
    summary = json.loads((tiny_project / "summaries/align.json").read_text())
    for key in ("drops", "duplicates", "reorders", "clock_jumps", "offsets_applied", "max_arrival_gap_ms"):
        assert key in summary
    run = Run(tiny_project)
    h = run.index.episodes[0].stream("joint_state").health
    assert abs(h.inter_arrival_p50_s - 0.01) < 0.002 and h.inter_arrival_p99_s >= h.inter_arrival_p95_s
    assert h.max_arrival_gap_s >= h.inter_arrival_p99_s


# ------------------------------------------------------------------------------------- fault run


def test_unmodelled_clock_offsets_are_estimated_and_applied(fault_project):
    run = Run(fault_project)
    injected = {(e.episode_uuid, inj["stream"]): inj["params"]["shift_s"] for e, inj in run.injections("clock_offset")}
    assert {stream for _, stream in injected} == {"joint_state", "gripper_state", "force"}
    errors: dict[str, list[float]] = {}
    for episode in run.index.episodes:
        uuid = episode.episode_uuid
        expected = {"camera.scene": SCENE_DELAY_S, "teleop.raw": DEVICE_DELAY_S}
        expected.update({stream: shift for (u, stream), shift in injected.items() if u == uuid})
        for s in episode.streams:
            truth = expected.get(s.stream, 0.0)
            if s.stream in expected:
                assert s.clock.status == "applied", (uuid, s.stream, s.clock)
                assert abs(s.clock.correction_s - truth) < FRAME_S, (uuid, s.stream, s.clock)
                errors.setdefault(s.stream, []).append(s.clock.correction_s - truth)
            elif s.clock.partner in expected:
                # A stream read against a corrected partner ends on its own clock's (zero) offset.
                assert abs(s.clock.correction_s) < FRAME_S, (uuid, s.stream, s.clock)
            else:
                assert s.clock.status != "applied" and s.clock.correction_s == 0.0, (uuid, s.stream, s.clock)
        if "camera.scene" in episode.missing_streams:
            continue
        scene = episode.stream("camera.scene")
        # Corrected, no frame is stamped after its own arrival; the probe's stamps alone put most there.
        assert scene.health.arrived_before_event == 0
        table, t = run.raw(uuid, "camera.scene")
        arrival = column_array(table, "t_arrival") - run.store.record(uuid).t_start
        assert np.mean(t > arrival) > 0.5
    # The refined controller estimate sits well inside a frame, not merely inside its 30 ms tolerance.
    assert all(abs(e) < 0.01 for e in errors["joint_state"]), errors
    for stream, errs in errors.items():
        print(f"{stream}: offset error ms {np.round(np.array(errs) * 1e3, 1).tolist()}")


def test_clock_jumps_are_found_where_injected_and_drops_raise_none(fault_project):
    run = Run(fault_project)
    expected = {}
    for episode, inj in run.injections("clock_jump"):
        table, _ = run.raw(episode.episode_uuid, inj["stream"])
        expected[(episode.episode_uuid, inj["stream"])] = (int(column_array(table, "seq")[inj["first_row"]]),
                                                           inj["params"]["shift_s"])
    found = {}
    for episode in run.index.episodes:
        for s in episode.streams:
            for step in s.health.clock_steps:
                found[(episode.episode_uuid, s.stream)] = step
    # Only the injected jumps: the congested link dropped ~30% of frames in bursts and raised no step.
    assert set(found) == set(expected)
    assert sum(s.health.drops for e in run.index.episodes for s in e.streams) > 300
    for key, (seq, shift) in expected.items():
        step = found[key]
        assert step.kind == "clock_jump" and step.corrected and step.seq == seq
        assert abs(step.step_s - shift) < 0.002, (key, step)


def test_drops_and_duplicates_match_the_ground_truth_frame_by_frame(fault_project, tiny_project):
    tp = fp = fn = 0
    for project in (fault_project, tiny_project):
        run = Run(project)
        for episode in run.index.episodes:
            truth = run.truth(episode.episode_uuid)
            for name, camera in truth["cameras"].items():
                if f"camera.{name}" in episode.missing_streams:
                    continue
                h = episode.stream(f"camera.{name}").health
                detected = {q for a, b in h.drop_ranges for q in range(a, b + 1)}
                last = max(set(range(camera["frames_rendered"])) - set(camera["dropped_seq"]))
                for a, b, c in (score(detected, interior(camera["dropped_seq"], last)),
                                score(set(h.duplicate_seq), set(camera["duplicated_seq"]))):
                    tp, fp, fn = tp + a, fp + b, fn + c
    assert fp == 0 and fn == 0 and tp > 400
    print(f"camera drops + duplicates: {tp} true, {fp} false, {fn} missed")
    run = Run(fault_project)
    (episode, inj), = [(e, i) for e, i in run.injections("frame_drop") if i["stream"] == "force"]
    assert episode.stream("force").health.drop_ranges == [inj["params"]["seq_dropped"]]
    others = [(e.episode_uuid, s.stream) for e in run.index.episodes for s in e.streams
              if s.health.drops and not s.stream.startswith("camera.") and (e, s.stream) != (episode, "force")]
    assert others == []


def test_reorders_are_the_samples_that_arrived_after_a_later_one(fault_project):
    run = Run(fault_project)
    (episode, inj), = run.injections("reorder")
    late = set(range(inj["first_row"], inj["last_row"] + 1, 2))  # every other sample of the window
    assert set(episode.stream("action.sent").health.reordered_seq) == late
    assert all(not e.stream("action.sent").health.reorders for e in run.index.episodes if e is not episode)
    # Camera frames the link delivered late are reordered wherever a later frame overtook them;
    # a late frame nobody overtook (its successors were lost) leaves nothing in the record to see.
    shown = hidden = 0
    for episode in run.index.episodes:
        for name, camera in run.truth(episode.episode_uuid)["cameras"].items():
            if f"camera.{name}" in episode.missing_streams:
                continue
            table, _ = run.raw(episode.episode_uuid, f"camera.{name}")
            seq, arrival = column_array(table, "seq"), column_array(table, "t_arrival")
            reordered = set(episode.stream(f"camera.{name}").health.reordered_seq)
            for q in camera["late_seq"]:
                overtaken = bool(np.any(arrival[seq > q] < arrival[seq == q].min()))
                assert (q in reordered) == overtaken
                shown, hidden = shown + overtaken, hidden + (not overtaken)
    print(f"late camera frames: {shown} reordered, {hidden} not overtaken")
    assert shown > 10


def test_masks_match_the_injected_faults(fault_project):
    run = Run(fault_project)
    counts = {}

    def add(kind, detected, expected):
        a, b, c = score(set(np.flatnonzero(detected)), set(np.flatnonzero(expected)))
        tp, fp, fn = counts.get(kind, (0, 0, 0))
        counts[kind] = (tp + a, fp + b, fn + c)

    by_uuid = {e.episode_uuid: e for e in run.index.episodes}
    # Scene frames lost on the link (bursts and the injected drop): the earlier frame stands in.
    for episode in run.index.episodes:
        if "camera.scene" in episode.missing_streams:
            continue
        table = run.table(episode)
        dropped = run.truth(episode.episode_uuid)["cameras"]["scene"]["dropped_seq"]
        add("scene frame lost -> repeated", column_array(table, "camera.scene.mask.repeated"),
            np.isin(column_array(table, "camera.wrist.seq"), dropped))
    # A frozen sensor: every frame whose value rests on (or is interpolated from) a held copy.
    for episode, inj in run.injections("frozen"):
        e = by_uuid[episode.episode_uuid]
        table = run.table(e)
        t = column_array(table, "t")
        raw, t_src = run.raw(e.episode_uuid, inj["stream"])
        t_src = t_src - e.stream(inj["stream"]).clock.correction_s
        first, last = inj["first_row"], inj["last_row"]
        if inj["stream"] == "gripper_state":  # held: the latest sample at or before t
            rest = np.searchsorted(t_src, t, side="right") - 1
            expected = (rest > first) & (rest <= last)
        else:  # interpolated between the two samples around t
            expected = (t > t_src[first]) & (t < t_src[last + 1])
        add(f"frozen {inj['stream']} -> repeated", column_array(table, f"{inj['stream']}.mask.repeated"), expected)
    # Samples that never arrived or carry a stuck stamp: frames beyond the stale age from the last
    # good sample are stale, then missing; nowhere else.
    windows = {}
    for kind in ("frame_drop", "timestamp_duplicate"):
        for episode, inj in run.injections(kind):
            if inj["stream"] == "force":
                windows[episode.episode_uuid] = (kind, inj)
    for episode in run.index.episodes:
        table = run.table(episode)
        t = column_array(table, "t")
        flagged = column_array(table, "force.mask.stale") | column_array(table, "force.mask.missing")
        expected = np.zeros(len(t), bool)
        if episode.episode_uuid in windows:
            kind, inj = windows[episode.episode_uuid]
            raw, t_src = run.raw(episode.episode_uuid, "force")
            seq = column_array(raw, "seq")
            if kind == "frame_drop":
                lo, hi = inj["params"]["seq_dropped"]
                before, after = t_src[seq == lo - 1][0], t_src[seq == hi + 1][0]
            else:  # the held row keeps its genuine stamp; the rest of the window is untrusted
                before, after = t_src[inj["first_row"]], t_src[inj["last_row"] + 1]
                stuck = episode.stream("force").health.stuck_ranges
                assert stuck == [[int(seq[inj["first_row"] + 1]), int(seq[inj["last_row"]])]]
            expected = (t > before + episode.stream("force").stale_age_s) & (t < after)
        add(f"force samples absent -> stale|missing", flagged, expected)
    # A camera the record declares but the store lacks: every frame missing, nothing filled.
    (episode, _), = run.injections("missing_modality")
    e = by_uuid[episode.episode_uuid]
    table = run.table(e)
    assert e.missing_streams == ["camera.scene"]
    assert column_array(table, "camera.scene.mask.missing").all()
    assert not any(column_array(table, f"camera.scene.mask.{k}").any() for k in MASK_KINDS if k != "missing")
    assert (column_array(table, "camera.scene.frame_index") == -1).all()
    assert np.isnan(column_array(table, "camera.scene.u")).all()
    add("missing modality -> missing", column_array(table, "camera.scene.mask.missing"), np.ones(table.num_rows, bool))
    for kind, (tp, fp, fn) in counts.items():
        print(f"{kind}: precision {tp / max(tp + fp, 1):.3f} recall {tp / max(tp + fn, 1):.3f} ({tp} frames)")
    assert all(fp == 0 and fn == 0 and tp > 0 for tp, fp, fn in counts.values()), counts


def test_switching_clock_sync_off_leaves_the_encoder_delay_in_place(fault_project, tmp_path):
    project = tmp_path / "off"
    shutil.copytree(fault_project, project, symlinks=True)
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["align"]["clock_sync"]["enabled"] = False
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    run_stage(project, "align")
    on, off = Run(fault_project), Run(project)
    episode_on = next(e for e in on.index.episodes if "camera.scene" not in e.missing_streams)
    episode_off = next(e for e in off.index.episodes if e.episode_uuid == episode_on.episode_uuid)
    scene = episode_off.stream("camera.scene")
    assert scene.clock.status == "disabled" and scene.clock.correction_s == 0.0
    assert scene.health.arrived_before_event > 0.5 * scene.health.samples
    # Scene frame shown per wrist frame, as rendered-frame numbers (both cameras expose together).
    lag = {}
    for name, run, episode in (("on", on, episode_on), ("off", off, episode_off)):
        table = run.table(episode)
        lag[name] = np.median(column_array(table, "camera.wrist.seq") - column_array(table, "camera.scene.seq"))
    # Corrected, the scene frame is the wrist frame's twin; uncorrected, it is from ~333 ms earlier.
    assert lag["on"] == 0 and lag["off"] == round(SCENE_DELAY_S * 20)


def test_a_truncated_video_leaves_its_clock_unverified_rather_than_failing(project_copy):
    store = RawStore(project_copy / "data/raw_store")
    uuid = store.episode_uuids[0]
    video = store.path(uuid, "camera.scene.mp4")
    video.chmod(0o644)
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    run_stage(project_copy, "align")
    scene = Run(project_copy).index.episodes[0].stream("camera.scene")
    assert scene.clock.status == "unavailable" and "signal unavailable" in scene.clock.reason
    assert scene.clock.correction_s == 0.0


@pytest.mark.parametrize("edit,key", [
    (lambda a: a["clock_sync"]["pairs"].reverse(), "align.clock_sync"),
    (lambda a: a["streams"]["joint_state"].update(stale_age_ms=50.0), "align.streams.joint_state"),
    (lambda a: a["clock_sync"]["pairs"][0]["stream"].update(name="camera.side"), "align.clock_sync.pairs"),
])
def test_impossible_align_configs_are_refused_naming_the_key(tmp_path, edit, key):
    params = yaml.safe_load((Path(__file__).resolve().parents[2] / "params.yaml").read_text())
    edit(params["align"])
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    with pytest.raises(InputError) as err:
        load_params(AlignParams, path)
    assert key in str(err.value)


def test_an_episode_without_its_master_camera_is_listed_unaligned_and_split_rejects_it(project_copy):
    from schemas.split import SplitManifest

    path = project_copy / "data/raw_store/manifest.json"
    path.chmod(0o644)
    manifest = json.loads(path.read_text())
    victim = manifest["episodes"][0]
    for name in ("camera.wrist.parquet", "camera.wrist.mp4"):
        victim["files"].pop(name)
    victim["missing_streams"] = ["camera.wrist"]
    victim["findings"] = [{"code": "missing_modality", "stream": "camera.wrist", "field": None,
                           "file": "camera.wrist.parquet", "rows": 0, "first_row": None,
                           "message": "camera.wrist declared, not recorded", "verdict": "conditional"}]
    victim["verdict"] = "conditional"
    victim["reasons"] = [{"code": "missing_modality", "detail": "camera.wrist declared, not recorded"}]
    path.write_text(json.dumps(manifest))
    run_stage(project_copy, "align")
    index = read_model(project_copy / "data/aligned/index.json", AlignedIndex)
    assert [(u.episode_uuid, u.code) for u in index.unaligned] == [(victim["episode_uuid"], "master_stream_missing")]
    assert victim["episode_uuid"] not in {e.episode_uuid for e in index.episodes} and index.episodes
    run_stage(project_copy, "split")
    split = read_model(project_copy / "data/splits/split_in_domain.json", SplitManifest)
    excluded = {e.episode_uuid: e for e in split.excluded}
    assert excluded[victim["episode_uuid"]].verdict == "reject"
    assert "align:master_stream_missing" in excluded[victim["episode_uuid"]].reasons


@pytest.mark.parametrize("kind,workers", [("process", 1), ("ray", 2)])
def test_outputs_are_byte_identical_across_executors_and_worker_counts(tiny_project, tmp_path, kind, workers):
    """The tiny run aligned with the default local pool (2 workers); inline and a local Ray cluster must agree."""
    from demogate.executor import ExecutorConfig
    from stages.align import align_all

    params = load_params(AlignParams, tiny_project / "params.yaml")
    assert params.executor.kind == "process" and params.executor.workers == 2
    out = tmp_path / "aligned"
    align_all(tiny_project / "data/raw_store", tiny_project / "data/calibration/registry.json", params.align, out,
              ExecutorConfig(kind=kind, workers=workers))
    reference = tiny_project / "data/aligned"
    files = sorted(p.relative_to(reference) for p in reference.rglob("*") if p.is_file())
    assert files and files == sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    for rel in files:
        assert (out / rel).read_bytes() == (reference / rel).read_bytes(), rel

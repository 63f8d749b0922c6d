"""split: causal split manifests named by their question, with frozen UUID lists, an overlap audit and coverage.

Admission obeys the gates: rejected and quarantined episodes never enter a split; a
conditional episode (a modality missing or degraded) enters only the splits whose question
does not read that modality. The holdout unit, and the further units a question forbids,
never cross train/test; the audit reports every unit and a forbidden overlap fails the stage.
Coverage crosses objects, initial-state bins, scenes, operators, calibration epochs and
outcomes, and lists the empty cells that should drive the next collection plan.
"""

from __future__ import annotations

import itertools
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
from pydantic import Field

from demogate.errors import InputError
from demogate.io import read_model, sha256_json, write_json, write_model
from demogate.rawstore import RawStore
from demogate.stage import atomic_outputs, load_params, run_stage, write_not_applicable
from demogate.verdicts import combined_verdicts, ingest_as_gate, read_gates
from schemas.aligned import AlignedIndex
from schemas.common import AuthorityState, StrictModel, Verdict
from schemas.gates import GateReport
from schemas.imported import ImportedEpisodeRecord
from schemas.raw import EpisodeRecord
from schemas.split import AUDIT_UNITS, Coverage, CoverageCell, Exclusion, HoldoutUnit, OverlapAudit, SplitManifest

STORE = Path("data/raw_store")
ALIGNED = Path("data/aligned/index.json")
GATES = [Path(f"reports/gates/gate_{g}.json") for g in "abcd"]
OUT = Path("data/splits")
COVERAGE = Path("reports/coverage.json")
SUMMARY = Path("summaries/split.json")

QUESTIONS = {
    "episode": "reproduce the same setup on unseen episodes",
    "object_instance": "generalise to a new object instance",
    "operator_id": "generalise to a new operator",
    "scene_id": "generalise to a new scene",
    "calibration_epoch": "stay robust across calibration epochs",
}
# Segments in which someone other than the demonstrating human held authority, or a human recovered.
ASSISTED_STATES = {AuthorityState.POLICY_AUTONOMOUS, AuthorityState.INTERVENTION_REQUESTED,
                   AuthorityState.HUMAN_RECOVERY, AuthorityState.HUMAN_CORRECTION}
NO_BLOCK = "(no block)"
UNKNOWN = "unknown"


class SplitSpec(StrictModel):
    holdout_unit: HoldoutUnit
    test_fraction: float = Field(gt=0, lt=1)
    forbid: list[HoldoutUnit] = Field(default_factory=list, description="further units that may not cross")
    reads: list[str] | None = Field(None, description="streams this question reads; None: split.reads")


class CoverageConfig(StrictModel):
    dimensions: list[str] = Field(min_length=1)
    plan: dict[str, list[str]] = Field(default_factory=dict, description="values asked for, per dimension")
    outcomes: list[str]


class SplitConfig(StrictModel):
    seed: int
    reads: list[str]
    splits: dict[str, SplitSpec] = Field(min_length=1)
    coverage: CoverageConfig


class SplitParams(StrictModel):
    split: SplitConfig


def outcome_of(record: EpisodeRecord | ImportedEpisodeRecord) -> str:
    """unassisted_success, assisted_success (anyone but the demonstrator held authority), failure or unknown."""
    if record.evaluation is not None:
        success = record.evaluation.success
    elif record.outcome is not None:
        success = record.outcome.operator_success
    else:
        return UNKNOWN  # nothing records how the episode ended (imported data)
    if not success:
        return "failure"
    assisted = any(t.to_state in ASSISTED_STATES for t in record.authority_transitions or [])
    return "assisted_success" if assisted else "unassisted_success"


def unit_values(store: RawStore, index: AlignedIndex, uuids: list[str]) -> dict[str, dict[str, str]]:
    """unit -> episode uuid -> value, for every audit and coverage unit."""
    epochs = {e.episode_uuid: e.calibration_epochs for e in index.episodes}
    out: dict[str, dict[str, str]] = {k: {} for k in (*AUDIT_UNITS, "initial_state_bin", "outcome")}
    for uuid in uuids:
        record = store.record(uuid)
        out["episode"][uuid] = uuid
        for unit in ("object_instance", "operator_id", "scene_id", "block_id"):
            value = getattr(record, unit)
            out[unit][uuid] = UNKNOWN if value is None else str(value)  # imported records may not name them
        # An unaligned episode has no epochs resolved; its block stands for them.
        out["calibration_epoch"][uuid] = "|".join(sorted(epochs.get(uuid, {}).values())) or record.block_id
        out["initial_state_bin"][uuid] = record.reset.initial_state_bin if record.reset is not None else UNKNOWN
        out["outcome"][uuid] = outcome_of(record)
    return out


def admission(verdict: Verdict, reasons: list[tuple[str, str | None]], reads: set[str]) -> str | None:
    """None when admitted; otherwise why not. ``reasons``: (gate:code, modality) of the episode's findings."""
    if verdict == Verdict.PASS:
        return None
    if verdict != Verdict.CONDITIONAL:
        return verdict.value
    unnamed = [code for code, modality in reasons if modality is None]
    if unnamed:
        return f"conditional on the whole episode ({', '.join(unnamed)})"
    needed = sorted({modality for _, modality in reasons if modality in reads})
    return f"conditional: the question reads {', '.join(needed)}" if needed else None


def make_split(name: str, spec: SplitSpec, cfg: SplitConfig, verdicts: dict, reasons: dict,
               units: dict[str, dict[str, str]]) -> SplitManifest:
    reads = sorted(spec.reads if spec.reads is not None else cfg.reads)
    why_not = {u: admission(verdicts[u][0], reasons[u], set(reads)) for u in verdicts}
    admitted = sorted(u for u, why in why_not.items() if why is None)
    excluded = [Exclusion(episode_uuid=u, verdict=verdicts[u][0].value, reasons=[*verdicts[u][1], f"split:{why}"]
                          if verdicts[u][0] == Verdict.CONDITIONAL else verdicts[u][1])
                for u, why in why_not.items() if why is not None]
    unit = spec.holdout_unit
    values = sorted({units[unit][u] for u in admitted})
    if len(values) < 2:
        raise InputError("params.yaml", f"split {name} ({QUESTIONS[unit]}) cannot be satisfied: its holdout unit "
                                        f"{unit} has {len(values)} value(s) among the {len(admitted)} admitted "
                                        f"episodes ({values}); it needs at least 2", field=f"split.splits.{name}")
    rng = np.random.default_rng(cfg.seed)
    order = [values[i] for i in rng.permutation(len(values))]
    n_test = min(len(values) - 1, max(1, math.ceil(spec.test_fraction * len(values))))
    test_values = set(order[:n_test])
    test = sorted(u for u in admitted if units[unit][u] in test_values)
    train = sorted(u for u in admitted if units[unit][u] not in test_values)
    forbidden = sorted({"episode", unit, *spec.forbid})
    for extra in spec.forbid:  # a unit the holdout does not imply: drop the training episodes that share it
        shared = {units[extra][u] for u in test}
        dropped = [u for u in train if units[extra][u] in shared]
        train = [u for u in train if u not in dropped]
        excluded += [Exclusion(episode_uuid=u, verdict=verdicts[u][0].value,
                               reasons=[*verdicts[u][1], f"split:shares {extra} {units[extra][u]} with test"])
                     for u in dropped]
    if not train:
        raise InputError("params.yaml", f"split {name} ({QUESTIONS[unit]}) cannot be satisfied: no training episode "
                                        f"is left once {spec.forbid} may not cross", field=f"split.splits.{name}")
    admitted = sorted(train + test)
    overlaps = {k: sorted({units[k][u] for u in train} & {units[k][u] for u in test}) for k in AUDIT_UNITS}
    query = {"question": QUESTIONS[unit], "holdout_unit": unit, "forbid": forbidden, "seed": cfg.seed,
             "test_fraction": spec.test_fraction, "reads": reads,
             "admission": "verdict == pass, or conditional on modalities the question does not read",
             "admitted": admitted}
    return SplitManifest(name=name, question=QUESTIONS[unit], holdout_unit=unit, reads=reads, seed=cfg.seed,
                         query=json.dumps(query, sort_keys=True), query_hash=sha256_json(query),
                         train=train, test=test,
                         admitted_conditional=[u for u in admitted if verdicts[u][0] == Verdict.CONDITIONAL],
                         excluded=sorted(excluded, key=lambda e: e.episode_uuid),
                         audit=OverlapAudit(units_checked=list(AUDIT_UNITS), forbidden=forbidden, overlaps=overlaps))


def coverage(cfg: CoverageConfig, units: dict[str, dict[str, str]], admitted: set[str]) -> Coverage:
    for dim in cfg.dimensions:
        if dim not in units:
            raise InputError("params.yaml", f"unknown coverage dimension {dim!r} (known: {sorted(units)})",
                             field="split.coverage.dimensions")
    uuids = sorted(units["episode"])
    expected = {**cfg.plan, "outcome": cfg.outcomes}
    values = {d: sorted(set(expected.get(d, [])) | {units[d][u] for u in uuids}) for d in cfg.dimensions}
    free = [d for d in cfg.dimensions if d != "calibration_epoch"]
    block_dims = [d for d in ("operator_id", "scene_id") if d in free]
    cells = []
    for combo in itertools.product(*(values[d] for d in free)):
        cell = dict(zip(free, combo))
        if "calibration_epoch" in cfg.dimensions:
            epochs = sorted({units["calibration_epoch"][u] for u in uuids
                             if all(units[d][u] == cell[d] for d in block_dims)}) or [NO_BLOCK]
        else:
            epochs = [None]
        for epoch in epochs:
            full = {d: (epoch if d == "calibration_epoch" else cell[d]) for d in cfg.dimensions}
            members = [u for u in uuids if all(units[d][u] == v for d, v in full.items())]
            cells.append(CoverageCell(values=full, collected=len(members),
                                      admitted=sum(u in admitted for u in members)))
    if "calibration_epoch" in values:
        values["calibration_epoch"] = sorted({c.values["calibration_epoch"] for c in cells})
    return Coverage(dimensions=list(cfg.dimensions), values=values, cells=cells)


class NothingAdmitted(Exception):
    """No episode passed the gates: there is nothing to split (a finding about the data, reported)."""

    def __init__(self, excluded: list[Exclusion], cover: Coverage):
        self.excluded, self.coverage = excluded, cover
        counts = Counter(e.verdict for e in excluded)
        codes = Counter(r.split(":")[1] if ":" in r else r for e in excluded for r in e.reasons)
        super().__init__(f"no episode is admitted ({', '.join(f'{n} {v}' for v, n in sorted(counts.items()))}); "
                         f"most frequent reasons: {', '.join(f'{c} x{n}' for c, n in codes.most_common(5))}")


def finding_modalities(reports: list[GateReport], uuid: str) -> list[tuple[str, str | None]]:
    return [(f"{r.gate}:{reason.code}", reason.modality)
            for r in reports if (ev := r.verdict_of(uuid)) is not None for reason in ev.reasons]


def split_all(store_root: Path, aligned_file: Path, gate_files: list[Path],
              cfg: SplitConfig) -> tuple[list[SplitManifest], Coverage]:
    store = RawStore(store_root)
    index = read_model(aligned_file, AlignedIndex)
    unaligned = {e.episode_uuid: e for e in index.unaligned}
    uuids = [e.episode_uuid for e in index.episodes] + list(unaligned)
    reports = [ingest_as_gate(store.manifest), *read_gates(gate_files)]
    verdicts = combined_verdicts(reports, uuids)
    reasons = {u: finding_modalities(reports, u) for u in uuids}
    for uuid, why in unaligned.items():  # no timeline, nothing to train on, whatever the gates say
        verdict, listed = verdicts[uuid]
        verdicts[uuid] = (Verdict.REJECT, [*listed, f"align:{why.code}"])
    units = unit_values(store, index, uuids)
    if not any(v in (Verdict.PASS, Verdict.CONDITIONAL) for v, _ in verdicts.values()):
        raise NothingAdmitted([Exclusion(episode_uuid=u, verdict=v.value, reasons=r) for u, (v, r) in verdicts.items()],
                              coverage(cfg.coverage, units, set()))
    manifests = [make_split(name, spec, cfg, verdicts, reasons, units) for name, spec in cfg.splits.items()]
    admitted = {u for m in manifests for u in m.train + m.test}
    return manifests, coverage(cfg.coverage, units, admitted)


def main() -> None:
    params = load_params(SplitParams)
    with atomic_outputs(OUT, COVERAGE, SUMMARY) as (out, coverage_path, summary):
        try:
            manifests, cover = split_all(STORE, ALIGNED, GATES, params.split)
        except NothingAdmitted as nothing:
            write_not_applicable(out, "split", str(nothing), cause="gate verdicts (reports/gates, ingest)")
            write_model(coverage_path, nothing.coverage)
            write_json(summary, {"splits": 0, "admitted": 0, "excluded": len(nothing.excluded), "train": 0,
                                 "test": 0})
            return
        for manifest in manifests:
            write_model(out / f"{manifest.name}.json", manifest)
        write_model(coverage_path, cover)
        first = manifests[0]
        write_json(summary, {"splits": len(manifests), "admitted": len(first.train) + len(first.test),
                             "excluded": len(first.excluded), "train": len(first.train), "test": len(first.test),
                             "coverage_cells": len(cover.cells), "coverage_empty_cells": len(cover.empty_cells),
                             **{f"{m.name}.test": len(m.test) for m in manifests}})


if __name__ == "__main__":
    run_stage("split", main)

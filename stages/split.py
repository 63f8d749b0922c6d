"""split: causal split manifests named by their question, with frozen UUID lists and an overlap audit.

Admission obeys the gates: rejected and quarantined episodes never enter a split;
conditional ones (a modality missing) are excluded because the default policy
reads every camera. The holdout unit decides what may not cross train/test; the
audit checks that unit and the episode itself, and a non-empty audit fails the stage.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from demogate.errors import InputError
from demogate.io import read_model, sha256_json, write_json, write_model
from demogate.rawstore import RawStore
from demogate.stage import atomic_outputs, load_params, run_stage, write_not_applicable
from demogate.verdicts import combined_verdicts, ingest_as_gate, read_gates
from schemas.aligned import AlignedIndex
from schemas.common import StrictModel, Verdict
from schemas.split import Exclusion, OverlapAudit, SplitManifest

STORE = Path("data/raw_store")
ALIGNED = Path("data/aligned/index.json")
GATES = [Path(f"reports/gates/gate_{g}.json") for g in "abcd"]
OUT = Path("data/splits")
SUMMARY = Path("summaries/split.json")

QUESTIONS = {
    "episode": "reproduce the same setup on unseen episodes",
    "object_instance": "generalise to a new object instance",
    "operator_id": "generalise to a new operator",
    "scene_id": "generalise to a new scene",
    "calibration_epoch": "stay robust across calibration epochs",
}


class SplitSpec(StrictModel):
    holdout_unit: Literal["episode", "object_instance", "operator_id", "scene_id", "calibration_epoch"]
    test_fraction: float = Field(gt=0, lt=1)


class SplitConfig(StrictModel):
    seed: int
    splits: dict[str, SplitSpec]


class SplitParams(StrictModel):
    split: SplitConfig


def unit_of(store: RawStore, index: AlignedIndex, uuid: str, unit: str) -> str:
    if unit == "episode":
        return uuid
    if unit == "calibration_epoch":
        epochs = next((e.calibration_epochs for e in index.episodes if e.episode_uuid == uuid), {})
        return "|".join(sorted(epochs.values()))
    return str(getattr(store.record(uuid), unit))


def make_split(name: str, spec: SplitSpec, seed: int, admitted: list[str], excluded: list[Exclusion],
               units: dict[str, dict[str, str]]) -> SplitManifest:
    unit = spec.holdout_unit
    values = sorted({units[unit][u] for u in admitted})
    if len(values) < 2:
        raise InputError("params.yaml", f"split {name}: holdout unit {unit} has {len(values)} value(s) among "
                                        "admitted episodes; need at least 2", field=f"split.splits.{name}")
    rng = np.random.default_rng(seed)
    order = [values[i] for i in rng.permutation(len(values))]
    n_test = min(len(values) - 1, max(1, math.ceil(spec.test_fraction * len(values))))
    test_values = set(order[:n_test])
    test = sorted(u for u in admitted if units[unit][u] in test_values)
    train = sorted(u for u in admitted if units[unit][u] not in test_values)
    checked = sorted({"episode", unit})
    overlaps = {k: sorted({units[k][u] for u in train} & {units[k][u] for u in test}) for k in checked}
    query = {"question": QUESTIONS[unit], "holdout_unit": unit, "seed": seed, "test_fraction": spec.test_fraction,
             "admission": "verdict == pass", "admitted": sorted(admitted)}
    return SplitManifest(name=name, question=QUESTIONS[unit], holdout_unit=unit, seed=seed,
                         query=json.dumps(query, sort_keys=True), query_hash=sha256_json(query),
                         train=train, test=test, excluded=excluded,
                         audit=OverlapAudit(units_checked=checked, overlaps=overlaps))


class NothingAdmitted(Exception):
    """No episode passed the gates: there is nothing to split (a finding about the data, reported)."""

    def __init__(self, excluded: list[Exclusion]):
        self.excluded = excluded
        counts = Counter(e.verdict for e in excluded)
        codes = Counter(r.split(":")[1] if ":" in r else r for e in excluded for r in e.reasons)
        super().__init__(f"no episode is admitted ({', '.join(f'{n} {v}' for v, n in sorted(counts.items()))}); "
                         f"most frequent reasons: {', '.join(f'{c} x{n}' for c, n in codes.most_common(5))}")


def split_all(store_root: Path, aligned_file: Path, gate_files: list[Path], cfg: SplitConfig) -> list[SplitManifest]:
    store = RawStore(store_root)
    index = read_model(aligned_file, AlignedIndex)
    unaligned = {e.episode_uuid: e for e in index.unaligned}
    uuids = [e.episode_uuid for e in index.episodes] + list(unaligned)
    verdicts = combined_verdicts([ingest_as_gate(store.manifest), *read_gates(gate_files)], uuids)
    for uuid, why in unaligned.items():  # no timeline, nothing to train on, whatever the gates say
        verdict, reasons = verdicts[uuid]
        verdicts[uuid] = (Verdict.REJECT, [*reasons, f"align:{why.code}"])
    admitted = [u for u in uuids if verdicts[u][0] == Verdict.PASS]
    excluded = [Exclusion(episode_uuid=u, verdict=verdicts[u][0].value, reasons=verdicts[u][1])
                for u in uuids if verdicts[u][0] != Verdict.PASS]
    if not admitted:
        raise NothingAdmitted(excluded)
    needed = {"episode"} | {s.holdout_unit for s in cfg.splits.values()}
    units = {k: {u: unit_of(store, index, u, k) for u in uuids} for k in needed}
    manifests = [make_split(name, spec, cfg.seed, admitted, excluded, units) for name, spec in cfg.splits.items()]
    for manifest in manifests:
        if not manifest.audit.empty:
            raise InputError(f"data/splits/{manifest.name}.json", f"overlap audit not empty: {manifest.audit.overlaps}",
                             field="audit")
    return manifests


def main() -> None:
    params = load_params(SplitParams)
    with atomic_outputs(OUT, SUMMARY) as (out, summary):
        try:
            manifests = split_all(STORE, ALIGNED, GATES, params.split)
        except NothingAdmitted as nothing:
            write_not_applicable(out, "split", str(nothing), cause="gate verdicts (reports/gates, ingest)")
            write_json(summary, {"splits": 0, "admitted": 0, "excluded": len(nothing.excluded), "train": 0,
                                 "test": 0})
            return
        for manifest in manifests:
            write_model(out / f"{manifest.name}.json", manifest)
        first = manifests[0]
        write_json(summary, {"splits": len(manifests), "admitted": len(first.train) + len(first.test),
                             "excluded": len(first.excluded), "train": len(first.train), "test": len(first.test)})


if __name__ == "__main__":
    run_stage("split", main)

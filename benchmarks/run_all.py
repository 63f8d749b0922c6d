"""Every benchmark figure in one table: value, target, whether it is met, and the command that reproduces it.

Rows (each a ratio against a baseline measured in the same run, or a count, since the host is shared):

- ``repro_share``: share of ``dvc repro`` wall time spent outside rendering and video encoding. The
  runner reproduces the whole DAG in a temporary git + DVC copy of this checkout (``--repro-config``:
  ``tiny`` or ``default``), stage by stage so that each stage's wall time is printed too; capture_sim,
  convert and evaluate record how long they waited for rendering and encoding (``demogate.timing`` spans
  in ``summaries/<stage>.json``: ``timings``). The share over the data stages (capture_sim to gate_e)
  is printed beside the whole DAG's.
- ``align``: ``benchmarks.align_throughput`` (align vs the per-frame reference, on the recorded episodes
  and on lengthened ones).
- ``audit``: ``benchmarks.audit_vs_peers`` (the audit vs the fastest peer checker on a defect fixture).
- ``convert``: ``benchmarks.convert_throughput`` (convert vs plain per-frame ``add_frame``; and convert with
  the project's executor workers vs 1 worker, the two releases compared byte for byte).
- ``memory``: convert's peak RSS (a fresh process and its executor workers, their total sampled from
  ``/proc``: ``convert_throughput.TreeMemory``) on the project's admitted episodes repeated 1x, 4x and 10x
  (``convert_throughput.build_view``); convert is the per-episode stage that holds the most per-episode data
  (decoded frames of every camera).
- ``scale_out``: ``benchmarks.scale_out`` (capture_sim's session with 2 executor workers vs 1, outputs
  byte-identical; the tiny experiment with 2 episodes per cell, 1 with ``--quick``).
- ``noop``: no-op ``dvc repro`` time, and the upstream stages DVC would rerun after an evaluate-only param
  change (``dvc repro --dry``), in a temporary git + DVC copy of ``--project`` with its outputs.

    MUJOCO_GL=egl python -m benchmarks.run_all --project /work/main [--quick] [--only ROW ...] [--json PATH]

``--project`` is a finished run (read only); the code measured is this checkout's.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import yaml

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
CHECKOUT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(CHECKOUT))

from tests.helpers import PROJECT_FILES, STAGE_ORDER, compose_params, copy_project, run, stage_env  # noqa: E402

# Every output dvc.yaml declares lives under one of these.
OUTPUT_ROOTS = ("data", "reports", "metrics", "models", "plots", "summaries")
# What the render/encode spans are called in the stages' summaries.
RENDER_ENCODE_SPANS = ("simulate_render_s", "video_encode_s")
EVALUATE_ONLY_PARAM = "evaluate.max_frames_per_episode"


@dataclass
class Row:
    key: str
    figure: str
    value: str | None  # None: not measured, and ``reason`` says why
    target: str
    met: bool | None
    command: str
    reason: str = ""
    data: dict | None = None


@dataclass
class Options:
    project: Path
    quick: bool
    repro_config: str
    work: Path


def _py(*args: str) -> str:
    return "MUJOCO_GL=egl " + shlex.join([sys.executable, *args]) + f"   # in {CHECKOUT}"


def _self_command(opts: Options, key: str) -> str:
    extra = ["--quick"] if opts.quick else []
    return _py("-m", "benchmarks.run_all", "--project", str(opts.project), "--repro-config", opts.repro_config,
               "--only", key, *extra)


def _dvc(repo: Path, *args: str, check: bool = True, timeout: int = 7200) -> tuple[float, subprocess.CompletedProcess]:
    start = time.perf_counter()
    proc = run([sys.executable, "-m", "dvc", *args], repo, check=check, timeout=timeout)
    return time.perf_counter() - start, proc


def _git_dvc_init(repo: Path) -> None:
    """Make ``repo`` a git + DVC repository with one commit, with this checkout's DVC settings."""
    (repo / ".gitignore").write_text(".venv/\n__pycache__/\n")
    run(["git", "init", "-q"], repo)
    run(["git", "config", "user.email", "bench@example.invalid"], repo)
    run(["git", "config", "user.name", "bench"], repo)
    _dvc(repo, "init", "-q")
    (repo / ".dvc/config").write_text((CHECKOUT / ".dvc/config").read_text())
    run(["git", "add", "-A"], repo)
    run(["git", "commit", "-qm", "benchmark copy"], repo)


def remove_tree(path: Path) -> None:
    """Remove a copy even where it holds the raw store's read-only files."""
    if path.exists():
        subprocess.run(["chmod", "-R", "u+w", str(path)], check=False)
        shutil.rmtree(path)


# ------------------------------------------------------------------------------------------------
# Row 1: share of dvc repro outside rendering and encoding
# ------------------------------------------------------------------------------------------------

def render_encode_seconds(summaries: Path) -> dict[str, dict[str, float]]:
    """The render / encode spans each stage recorded in its summary (stages without spans are absent)."""
    out = {}
    for stage in STAGE_ORDER:
        path = summaries / f"{stage}.json"
        timings = json.loads(path.read_text()).get("timings", {}) if path.is_file() else {}
        spans = {k: v for k, v in timings.items() if k in RENDER_ENCODE_SPANS}
        if spans:
            out[stage] = {**spans, "total_s": timings["total_s"]}
    return out


# The stages that make the dataset (capture to the release's QA); train, evaluate and report come after.
DATA_STAGES = STAGE_ORDER[:STAGE_ORDER.index("gate_e") + 1]


def repro_share(opts: Options) -> Row:
    """The whole DAG reproduced stage by stage (``dvc repro --single-item`` in DAG order, each timed), so
    the share comes with each stage's wall time; every stage's time includes its own DVC invocation."""
    repo = opts.work / f"repro_{opts.repro_config}"
    remove_tree(repo)
    copy_project(repo)
    compose_params(repo, ["experiment=tiny"] if opts.repro_config == "tiny" else [])
    _git_dvc_init(repo)
    walls = {}
    for stage in STAGE_ORDER:
        print(f"[run_all] repro_share: dvc repro --single-item {stage}", file=sys.stderr, flush=True)
        walls[stage], proc = _dvc(repo, "repro", "--single-item", stage)
        if f"Running stage '{stage}'" not in proc.stdout:
            raise RuntimeError(f"{repo}: `dvc repro --single-item {stage}` did not run it")
    spans = render_encode_seconds(repo / "summaries")
    if not {"capture_sim", "convert"} <= spans.keys():
        raise RuntimeError(f"{repo}/summaries: capture_sim or convert recorded no render/encode timings")
    inside = {stage: sum(v for k, v in s.items() if k in RENDER_ENCODE_SPANS) for stage, s in spans.items()}
    wall = sum(walls.values())
    share = (wall - sum(inside.values())) / wall
    data_wall = sum(walls[s] for s in DATA_STAGES)
    data_share = (data_wall - sum(v for s, v in inside.items() if s in DATA_STAGES)) / data_wall
    outside = sorted(((walls[s] - inside.get(s, 0.0), s) for s in STAGE_ORDER), reverse=True)
    per_stage = ", ".join(f"{s} {walls[s]:.0f} s" + (f" (render/encode {inside[s]:.0f} s)" if s in inside else "")
                          for s in STAGE_ORDER)
    return Row("repro_share", f"share of `dvc repro` wall time ({opts.repro_config} config, {len(walls)} stages) "
               "outside rendering and video encoding", f"{share:.0%} ({wall - sum(inside.values()):.0f} of {wall:.0f} s); "
               f"data stages capture_sim..gate_e {data_share:.0%} ({data_wall:.0f} s)",
               "<= 15%", share <= 0.15, _self_command(opts, "repro_share"),
               reason=f"largest outside: " + ", ".join(f"{s} {v:.0f} s" for v, s in outside[:4])
                      + f"; per stage: {per_stage}",
               data={"wall_s": wall, "stage_wall_s": walls, "render_encode_s": inside, "share_outside": share,
                     "data_stages_share_outside": data_share, "spans": spans})


# ------------------------------------------------------------------------------------------------
# Row 2: align vs the per-frame reference
# ------------------------------------------------------------------------------------------------

def align_vs_reference(opts: Options) -> Row:
    """Both lengths the align benchmark measures: the project's episodes as recorded, and lengthened."""
    from benchmarks.align_throughput import measure_throughput
    from demogate.rawstore import RawStore
    from demogate.stage import load_params
    from stages.align import AlignParams

    minutes, repeats = (0.5, 3) if opts.quick else (5.0, 20)
    cfg = load_params(AlignParams, CHECKOUT / "params.yaml").align
    store = RawStore(opts.project / "data/raw_store")
    recorded = measure_throughput(store, cfg, repeats, None)
    long = measure_throughput(store, cfg, repeats, minutes)
    return Row("align", f"align vs per-frame reference ({recorded['episodes']} episodes as recorded, "
               f"~{recorded['episode_s']:.0f} s each; and lengthened to ~{long['episode_s'] / 60:.1f} min)",
               f"{recorded['ratio']:.0f}x as recorded ({recorded['named_ratio']:.0f}x with named columns); "
               f"{long['ratio']:.0f}x lengthened ({long['named_ratio']:.0f}x)", ">= 100x",
               min(recorded["ratio"], long["ratio"], recorded["named_ratio"], long["named_ratio"]) >= 100,
               _py("-m", "benchmarks.align_throughput", "--project", str(opts.project), "--repeats", str(repeats),
                   "--minutes", str(minutes)),
               reason=f"max |reference - align| {max(recorded['max_abs_diff'], long['max_abs_diff']):.2g}; met "
                      "only where both lengths reach the target, with and without cutting every field into its "
                      "named column (views, as align_episode hands them to its writer)",
               data={"recorded": recorded, "lengthened": long})


# ------------------------------------------------------------------------------------------------
# Row 3: audit vs the fastest peer
# ------------------------------------------------------------------------------------------------

def audit_vs_fastest_peer(opts: Options) -> Row:
    from benchmarks import audit_vs_peers as avp

    frames, repeat = (150, 1) if opts.quick else (900, 3)
    command = _py(str(CHECKOUT / "benchmarks/audit_vs_peers.py"), "--frames", str(frames), "--small-frames", "0",
                  "--repeat", str(repeat))
    figure = "audit vs fastest peer on the 12-defect fixture (frames/s ratio; defects found)"
    if not avp.PEER_BIN.is_dir():
        return Row("audit", figure, None, ">= 3x and more defects", None, command,
                   reason=f"peers not installed: bash {CHECKOUT / 'benchmarks/peers/setup.sh'}")
    env = dict(os.environ, HF_HUB_OFFLINE="1", PYTHONPATH=str(CHECKOUT))
    with tempfile.TemporaryDirectory(dir=opts.work) as tmp:
        root, out_dir = Path(tmp) / "dataset", Path(tmp) / "reports"
        out_dir.mkdir()
        defects, total = avp._build(root, frames)
        results = avp._run_all(root, out_dir, repeat, env)
    ours = next(r for r in results if r.tool == "demogate-audit")
    peers = [r for r in results if not r.tool.startswith("demogate-audit")]
    if not peers:
        return Row("audit", figure, None, ">= 3x and more defects", None, command,
                   reason=f"no peer ran from {avp.PEER_BIN}: bash {CHECKOUT / 'benchmarks/peers/setup.sh'}")
    fastest = min(peers, key=lambda r: r.wall_s)
    found = {r.tool: len(avp.score(r.findings, defects)[0]) for r in results}
    ratio = fastest.wall_s / ours.wall_s
    return Row("audit", figure, f"{ratio:.2f}x vs {fastest.tool}; {found[ours.tool]} vs {found[fastest.tool]} "
               f"of {len(defects)} defects", ">= 3x and more defects",
               ratio >= 3 and found[ours.tool] > max(found[p.tool] for p in peers), command,
               reason=f"{total} frames, whole-process wall time, best of {repeat}",
               data={"frames": total, "wall_s": {r.tool: r.wall_s for r in results}, "defects_found": found})


# ------------------------------------------------------------------------------------------------
# Rows 4 and 5: convert vs plain add_frame; convert's peak memory at 1x / 4x / 10x
# ------------------------------------------------------------------------------------------------

def _convert_runs(opts: Options, factor: int, modes: tuple[str, ...], one_worker: bool = False) -> dict[str, dict]:
    """``modes`` at ``factor`` x the project's episodes; ``one_worker``: convert again with 1 executor worker, its
    release compared byte for byte with the project's worker count's (``byte_identical``)."""
    from benchmarks.convert_throughput import build_view, measure

    work = opts.work / "convert"
    view = work / f"x{factor}"
    admitted = build_view(opts.project, view, factor)
    out = {}
    runs = [(mode, mode, None) for mode in modes] + ([("convert_1_worker", "convert", 1)] if one_worker else [])
    for name, mode, workers in runs:
        dest = work / f"out_{name}_x{factor}"
        remove_tree(dest)
        out[name] = {**measure(view, mode, dest, workers), "admitted": admitted}
    if one_worker:
        from demogate.io import read_tree

        trees = [read_tree(d) for d in (work / f"out_convert_x{factor}", work / f"out_convert_1_worker_x{factor}")]
        out["convert_1_worker"]["byte_identical"] = trees[0] == trees[1]
    for name, _, _ in runs:
        remove_tree(work / f"out_{name}_x{factor}")
    return out


def convert_vs_add_frame(opts: Options) -> Row:
    runs = _convert_runs(opts, 1, ("baseline", "convert"), one_worker=True)
    c, b, one = runs["convert"], runs["baseline"], runs["convert_1_worker"]
    ratio = c["frames_per_s"] / b["frames_per_s"]
    return Row("convert", f"convert vs plain per-frame add_frame ({c['episodes']} episodes, {c['frames']} frames); "
                          "convert with the project's executor workers vs 1",
               f"{ratio:.2f}x ({c['frames_per_s']:.0f} vs {b['frames_per_s']:.0f} frames/s); "
               f"{one['seconds'] / c['seconds']:.2f}x vs 1 worker ({one['seconds']:.0f} vs {c['seconds']:.0f} s, "
               f"release byte-identical: {one['byte_identical']})",
               "> 1x (no target set)", ratio > 1.0,
               _py("-m", "benchmarks.convert_throughput", "--project", str(opts.project), "--factors", "1",
                   "--workers", "1", "2"),
               data=runs)


def memory_scaling(opts: Options) -> Row:
    factors = (1, 4, 10)
    peaks = {f: _convert_runs(opts, f, ("convert",))["convert"] for f in factors}
    base = peaks[1]["peak_rss_mib"]
    ratios = {f: peaks[f]["peak_rss_mib"] / base for f in factors}
    return Row("memory", f"convert peak RSS at 1x / 4x / 10x the project's {peaks[1]['episodes']} episodes",
               " / ".join(f"{peaks[f]['peak_rss_mib']:.0f}" for f in factors) + f" MiB (10x = {ratios[10]:.2f}x)",
               "10x <= 1.2x", ratios[10] <= 1.2,
               _py("-m", "benchmarks.convert_throughput", "--project", str(opts.project), "--factors",
                   *map(str, factors)),
               reason="peak total RSS, sampled every 50 ms, of a fresh process running stages.convert.convert "
                      "and its executor workers, on the episodes repeated with fresh UUIDs "
                      "(benchmarks.convert_throughput: build_view, TreeMemory)",
               data={str(f): peaks[f] for f in factors})


# ------------------------------------------------------------------------------------------------
# Row 6: capture_sim with 2 executor workers vs 1
# ------------------------------------------------------------------------------------------------

def scale_out(opts: Options) -> Row:
    from benchmarks.scale_out import measure_speedup

    episodes_per_cell = 1 if opts.quick else 2
    work = opts.work / "scale_out"
    remove_tree(work)
    result = measure_speedup(work, episodes_per_cell, workers=2)
    remove_tree(work)
    w = result["wall_s"]
    return Row("scale_out", f"capture_sim wall time, 2 executor workers vs 1 ({result['episodes']} episodes + "
               f"{result['calibration_blocks']} calibration blocks, tiny config)",
               f"{result['speedup']:.2f}x ({w['1']:.0f} vs {w['2']:.0f} s)", f">= {result['target']}x",
               result["met"], _py("-m", "benchmarks.scale_out", "--episodes-per-cell", str(episodes_per_cell)),
               reason=f"{result['files_identical']} output files byte-identical; load average (1, 5, 15 min) "
                      f"{result['load_average_before']} before, {result['load_average_after']} after, "
                      f"{result['cpus']} CPUs; host parallelism before / after {result['host_parallelism']} "
                      "(2 CPU-bound processes together vs in turn; 2.0 on idle cores)",
               data=result)


# ------------------------------------------------------------------------------------------------
# Row 7: no-op dvc repro, and what an evaluate-only change reruns
# ------------------------------------------------------------------------------------------------

def finished_copy(project: Path, repo: Path) -> Path:
    """A git + DVC repository holding ``project``'s code, params, outputs and (if it has one) dvc.lock."""
    remove_tree(repo)
    repo.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in (*PROJECT_FILES, "dvc.lock", *OUTPUT_ROOTS):
        src = project / name
        if src.is_dir():
            shutil.copytree(src, repo / name, ignore=ignore, symlinks=True)
        elif src.is_file():
            shutil.copy2(src, repo / name)
    _git_dvc_init(repo)
    return repo


def stale_stages(repo: Path) -> dict[str, list[str]]:
    """What `dvc status` says is out of date, per stage; outputs merely absent from a fresh copy's cache
    read ``not in cache`` and are not staleness."""
    _, proc = _dvc(repo, "status", "--json")
    out = {}
    for stage, entries in json.loads(proc.stdout or "{}").items():
        reasons = set()
        for entry in entries:
            for kind, changes in (entry.items() if isinstance(entry, dict) else [(str(entry), {})]):
                states = set(changes.values()) if isinstance(changes, dict) else {str(changes)}
                reasons |= {f"{kind}: {state}" for state in states}
        out[stage] = sorted(reasons)
    return out


def downstream_of(stage: str) -> set[str]:
    """``stage`` and every stage that (transitively) reads one of its outputs, from dvc.yaml."""
    stages = yaml.safe_load((CHECKOUT / "dvc.yaml").read_text())["stages"]
    outs = {name: {o if isinstance(o, str) else next(iter(o))
                   for kind in ("outs", "metrics", "plots") for o in spec.get(kind, [])}
            for name, spec in stages.items()}
    found, frontier = {stage}, [stage]
    while frontier:
        produced = outs[frontier.pop()]
        for name, spec in stages.items():
            if name not in found and produced & set(spec.get("deps", [])):
                found.add(name)
                frontier.append(name)
    return found


def noop_repro(opts: Options) -> Row:
    repo = finished_copy(opts.project, opts.work / "noop")
    committed = ""
    status = stale_stages(repo)
    stale = {k: v for k, v in status.items() if any("not in cache" not in r for r in v)}
    if status:
        # Record the copied outputs (and, where the project's lock is stale, its code) so the no-op is one.
        _dvc(repo, "commit", "-f", "-q")
        committed = (f"dvc.lock stale for {sorted(stale)}; " if stale else "") + \
            f"`dvc commit -f` first ({len(status)} stages had outputs not in the fresh copy's cache). "
    first, _ = _dvc(repo, "repro")  # hashes every output once into DVC's state database
    runs = []
    for _ in range(1 if opts.quick else 3):
        seconds, proc = _dvc(repo, "repro")
        runs.append(seconds)
        rerun = re.findall(r"Running stage '([^']+)'", proc.stdout)
        if rerun:
            raise RuntimeError(f"no-op dvc repro in {repo} ran {rerun}")
    params = yaml.safe_load((repo / "params.yaml").read_text())
    section, key = EVALUATE_ONLY_PARAM.split(".")
    params[section][key] = int(params[section][key]) + 1
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    _, dry = _dvc(repo, "repro", "--dry")
    would_run = re.findall(r"Running stage '([^']+)'", dry.stdout)
    upstream = sorted(set(would_run) - downstream_of("evaluate"))
    best = min(runs)
    return Row("noop", f"no-op `dvc repro` time; upstream stages rerun after changing {EVALUATE_ONLY_PARAM}",
               f"{best:.1f} s; {len(upstream)} upstream rerun ({', '.join(would_run) or 'none'} would run)",
               "<= 2 s; 0", best <= 2.0 and not upstream, _self_command(opts, "noop"),
               reason=f"{committed}first repro after the copy (DVC hashes every output) {first:.1f} s; "
                      f"no-op runs {', '.join(f'{s:.1f}' for s in runs)} s; read from `dvc repro --dry`",
               data={"first_s": first, "noop_s": runs, "would_run": would_run, "upstream": upstream,
                     "stale_before": stale})


ROWS: dict[str, Callable[[Options], Row]] = {
    "repro_share": repro_share, "align": align_vs_reference, "audit": audit_vs_fastest_peer,
    "convert": convert_vs_add_frame, "memory": memory_scaling, "scale_out": scale_out, "noop": noop_repro,
}
FIGURES = {"repro_share": "share of `dvc repro` wall time outside rendering and video encoding",
           "align": "align vs per-frame reference", "audit": "audit vs fastest peer",
           "convert": "convert vs plain per-frame add_frame", "memory": "convert peak RSS at 1x / 4x / 10x",
           "scale_out": "capture_sim wall time, 2 executor workers vs 1",
           "noop": "no-op `dvc repro` time; upstream stages rerun after an evaluate-only change"}
TARGETS = {"repro_share": "<= 15%", "align": ">= 100x", "audit": ">= 3x and more defects",
           "convert": "> 1x (no target set)", "memory": "10x <= 1.2x", "scale_out": ">= 1.7x", "noop": "<= 2 s; 0"}


def measure_row(key: str, opts: Options) -> Row:
    """One row; a benchmark that fails gives a row saying why, never a number."""
    try:
        return ROWS[key](opts)
    except Exception as exc:  # noqa: BLE001 - the table must show every row
        traceback.print_exc()
        return Row(key, FIGURES[key], None, TARGETS[key], None, _self_command(opts, key),
                   reason=f"failed: {type(exc).__name__}: {str(exc).strip().splitlines()[0][:300] if str(exc).strip() else ''}")


def markdown(rows: list[Row]) -> str:
    def cell(text: str) -> str:
        return text.replace("|", "\\|").replace("\n", " ")

    lines = ["| figure | value | target | met? | command |", "|---|---|---|---|---|"]
    for r in rows:
        value = r.value if r.value is not None else f"not measured: {r.reason}"
        met = {True: "yes", False: "no", None: "n/a"}[r.met]
        lines.append(f"| {cell(r.figure)} | {cell(value)} | {cell(r.target)} | {met} | `{cell(r.command)}` |")
    notes = [f"- {r.key}: {r.reason}" for r in rows if r.value is not None and r.reason]
    return "\n".join(lines + ([""] + notes if notes else []))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--project", type=Path, required=True, help="a finished run (outputs up to report); read only")
    ap.add_argument("--quick", action="store_true", help="shorter episodes, fewer repeats, smaller fixtures")
    ap.add_argument("--repro-config", choices=["tiny", "default"], default="default",
                    help="the experiment the timed `dvc repro` of row repro_share runs")
    ap.add_argument("--only", nargs="+", choices=list(ROWS), help="measure these rows only")
    ap.add_argument("--work", type=Path, help="scratch directory (default: a new temporary one, removed after)")
    ap.add_argument("--json", type=Path, default=Path("benchmarks_table.json"), help="where the table goes as JSON")
    args = ap.parse_args(argv)
    project = args.project.resolve()
    if not (project / "data/raw_store/manifest.json").is_file():
        ap.error(f"{project}: no data/raw_store/manifest.json: --project takes a finished run")
    work = (args.work or Path(tempfile.mkdtemp(prefix="demogate-bench-"))).resolve()
    work.mkdir(parents=True, exist_ok=True)
    opts = Options(project, args.quick, args.repro_config, work)
    try:
        rows = []
        for key in args.only or list(ROWS):
            print(f"[run_all] {key}", file=sys.stderr, flush=True)
            rows.append(measure_row(key, opts))
    finally:
        if args.work is None:
            remove_tree(work)
    table = markdown(rows)
    print(table)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"project": str(project), "quick": args.quick,
                                     "repro_config": args.repro_config, "rows": [asdict(r) for r in rows],
                                     "markdown": table}, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

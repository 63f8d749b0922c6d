# The demogate DAG. Each stage lists its own module, the contracts it reads (schemas/),
# the library it uses, its inputs, and only the params sections it validates.
stages:
  capture_sim:
    cmd: python -m stages.capture_sim
    deps: [stages/capture_sim.py, demogate/executor.py, demogate/sim, demogate/recorder.py, demogate/faults.py,
           demogate/clocks.py, demogate/calibration.py, demogate/video.py, demogate/timing.py, schemas]
    params: [robot, task, capture, executor]
    outs: [data/capture, data/capture_truth]
    metrics: [{summaries/capture_sim.json: {cache: false}}]
  ingest:
    cmd: python -m stages.ingest
    # The source is config: data/capture (capture_sim) by default, or an imported recording.
    deps: [stages/ingest.py, demogate/executor.py, demogate/validate.py, demogate/rawstore.py, demogate/importers, schemas,
           "${source.path}"]
    params: [ingest, source, executor]
    outs: [data/raw_store]
    metrics: [{summaries/ingest.json: {cache: false}}]
  calibrate:
    cmd: python -m stages.calibrate
    # The robot model (kinematics + scene) turns hand-eye joint positions into gripper poses.
    deps: [stages/calibrate.py, demogate/calibration.py, demogate/rawstore.py, demogate/sim/kinematics.py,
           demogate/sim/scene.py, schemas, data/raw_store]
    params: [calibrate]
    outs: [data/calibration]
    metrics: [{summaries/calibrate.json: {cache: false}}]
  align:
    cmd: python -m stages.align
    deps: [stages/align.py, demogate/executor.py, demogate/imported_align.py, demogate/timeline.py, demogate/timeline_kernels.py, demogate/clocks.py, demogate/clock_sync.py, demogate/stream_health.py,
           demogate/video.py, demogate/sim/kinematics.py, demogate/sim/scene.py, schemas, data/raw_store, data/calibration]
    params: [align, executor]
    outs: [data/aligned]
    metrics: [{summaries/align.json: {cache: false}}]
  gate_a:
    cmd: python -m stages.gate_a
    deps: [stages/gate_a.py, demogate/executor.py, demogate/gatekit.py, demogate/imported_qa.py, demogate/validator_selftest.py, demogate/faults.py, demogate/parity.py, demogate/golden, demogate/mapping_replay.py,
           demogate/raw_replay.py, demogate/sim, schemas, data/raw_store, data/calibration]
    params: [robot, qa, executor]
    outs: [{reports/gates/gate_a.json: {cache: false}}]
    metrics: [{summaries/gate_a.json: {cache: false}}]
  gate_b:
    cmd: python -m stages.gate_b
    deps: [stages/gate_b.py, demogate/executor.py, demogate/gatekit.py, demogate/imported_qa.py, demogate/validator_selftest.py, demogate/faults.py, demogate/event_timeline.py, demogate/clocks.py, schemas,
           data/raw_store]
    params: [qa, executor]
    outs: [{reports/gates/gate_b.json: {cache: false}}]
    metrics: [{summaries/gate_b.json: {cache: false}}]
  gate_c:
    cmd: python -m stages.gate_c
    deps: [stages/gate_c.py, demogate/executor.py, demogate/gatekit.py, demogate/imported_qa.py, demogate/sim, schemas, data/raw_store, data/calibration]
    params: [robot, qa, executor]
    outs: [{reports/gates/gate_c.json: {cache: false}}]
    metrics: [{summaries/gate_c.json: {cache: false}}]
  gate_d:
    cmd: python -m stages.gate_d
    deps: [stages/gate_d.py, demogate/executor.py, demogate/gatekit.py, demogate/imported_qa.py, demogate/validator_selftest.py, demogate/faults.py, demogate/raw_replay.py, demogate/interface_replay.py,
           demogate/trajectory_qa.py, demogate/clocks.py, demogate/sim, schemas, data/aligned, data/raw_store]
    params: [robot, qa, executor]
    outs: [{reports/gates/gate_d.json: {cache: false}}]
    metrics: [{summaries/gate_d.json: {cache: false}}]
  split:
    cmd: python -m stages.split
    deps: [stages/split.py, demogate/verdicts.py, schemas, data/raw_store, data/aligned, reports/gates/gate_a.json,
           reports/gates/gate_b.json, reports/gates/gate_c.json, reports/gates/gate_d.json]
    params: [split]
    outs: [data/splits, {reports/coverage.json: {cache: false}}]
    metrics: [{summaries/split.json: {cache: false}}]
  convert:
    cmd: python -m stages.convert
    deps: [stages/convert.py, demogate/lerobot_io.py, demogate/executor.py, demogate/io.py, demogate/timing.py, demogate/release_stats.py, demogate/video.py, demogate/release_manifest.py,
           demogate/release/store.py, demogate/sim/kinematics.py, demogate/sim/scene.py, demogate/sim/safety.py,
           schemas, requirements.lock, data/raw_store, data/aligned, data/calibration, data/splits,
           reports/gates/gate_a.json, reports/gates/gate_b.json,
           reports/gates/gate_c.json, reports/gates/gate_d.json]
    params: [robot, task, convert, executor]
    outs: [data/release, {data/release_lineage.json: {cache: false}}]
    metrics: [{summaries/convert.json: {cache: false}}]
  gate_e:
    cmd: python -m stages.gate_e
    deps: [stages/gate_e.py, demogate/gatekit.py, demogate/lerobot_io.py, demogate/timing.py, schemas, data/release, data/aligned,
           data/raw_store]
    outs: [{reports/gates/gate_e.json: {cache: false}}]
    metrics: [{summaries/gate_e.json: {cache: false}}]
  train:
    cmd: python -m stages.train
    deps: [stages/train.py, demogate/policy.py, demogate/training_targets.py, demogate/release_stats.py, schemas,
           data/release, data/splits, reports/gates/gate_e.json]
    params: [train]
    outs: [models/act]
    metrics: [{metrics/train.json: {cache: false}}]
    plots: [{plots/train_loss: {cache: false, x: step, y: loss}}]  # one curve per split question
  evaluate:
    cmd: python -m stages.evaluate
    deps: [stages/evaluate.py, stages/capture_sim.py, demogate/policy.py, demogate/policy_runner.py,
           demogate/training_targets.py, demogate/timing.py, demogate/sim, schemas, models/act, data/release, data/splits]
    params: [robot, task, capture, evaluate]
    outs: [{reports/evaluate.json: {cache: false}}]
    metrics: [{metrics/evaluate.json: {cache: false}}, {summaries/evaluate.json: {cache: false}}]
  report:
    cmd: python -m stages.report
    deps: [stages/report.py, demogate/report_plots.py, demogate/corruption_table.py, schemas, data/release,
           data/release_lineage.json, data/calibration, data/splits, data/aligned, data/raw_store,
           reports/coverage.json,
           reports/gates/gate_a.json, reports/gates/gate_b.json, reports/gates/gate_c.json, reports/gates/gate_d.json,
           reports/gates/gate_e.json, metrics/train.json, metrics/evaluate.json]
    params: [report]
    outs: [{reports/release: {cache: false}}]
    metrics: [{summaries/report.json: {cache: false}}]

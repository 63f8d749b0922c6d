"""atomic_outputs: a stage's outputs are replaced whole or not at all, and a killed run leaves nothing behind."""

import pytest

from demogate.stage import atomic_outputs


def test_what_a_killed_run_left_staged_is_removed_and_the_previous_output_kept(tmp_path):
    target = tmp_path / "models" / "act"
    target.mkdir(parents=True)
    (target / "weights").write_text("previous run")
    killed = tmp_path / "models" / ".act.k1ll3d"  # a SIGKILLed run's staging: no cleanup ran
    (killed / "act").mkdir(parents=True)
    (killed / "act" / "weights").write_text("half written")
    neighbour = tmp_path / "models" / ".actor.keep"  # another output's name: not this target's staging
    neighbour.mkdir()
    with atomic_outputs(target) as (out,):
        assert not killed.exists()
        assert (target / "weights").read_text() == "previous run"  # untouched until the block succeeds
        out.mkdir()
        (out / "weights").write_text("this run")
    assert (target / "weights").read_text() == "this run"
    assert sorted(p.name for p in (tmp_path / "models").iterdir()) == [".actor.keep", "act"]


def test_a_failed_block_leaves_the_target_and_no_staging(tmp_path):
    target = tmp_path / "report.json"
    target.write_text("previous")
    with pytest.raises(RuntimeError, match="stage failed"):
        with atomic_outputs(target) as (out,):
            out.write_text("partial")
            raise RuntimeError("stage failed")
    assert target.read_text() == "previous"
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]

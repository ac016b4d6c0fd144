"""A failed chain (the demo) never replaces a complete one, and nothing it did not write is lost."""

import json

import pytest

from ndp_cli.pipeline.demo import DEMO_RECORD
from ndp_cli.pipeline.folder import kept_until_done


def _complete_demo(out, tag):
    (out / "train").mkdir(parents=True)
    (out / "train" / "model.npz").write_text(tag)
    (out / "fly_nmpc").mkdir()
    (out / "fly_nmpc" / "summary.json").write_text(tag)
    (out / "demo.json").write_text(json.dumps({"tag": tag}))


def _tree(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_a_failed_demo_goes_beside_and_the_complete_one_comes_back(tmp_path):
    out = tmp_path / "demo"
    _complete_demo(out, "good")
    (out / "notes.txt").write_text("the researcher's own notes")
    before = _tree(out)
    with pytest.raises(KeyboardInterrupt), kept_until_done(out, DEMO_RECORD):
        assert not out.exists()  # the new demo runs in place, the complete one waits beside
        (out / "train").mkdir(parents=True)
        (out / "train" / "model.npz").write_text("partial")
        raise KeyboardInterrupt
    assert _tree(out) == before
    assert _tree(tmp_path / "demo.failed") == {"train/model.npz": b"partial"}
    assert not (tmp_path / "demo.previous").exists()


def test_a_finished_demo_replaces_the_previous_one_and_keeps_foreign_files(tmp_path):
    out = tmp_path / "demo"
    _complete_demo(out, "old")
    (out / "fly_extra_old").mkdir()  # a controller the new demo does not fly: the old demo's, it goes
    (out / "notes.txt").write_text("the researcher's own notes")
    with kept_until_done(out, DEMO_RECORD):
        _complete_demo(out, "new")
    assert _tree(out) == {"train/model.npz": b"new", "fly_nmpc/summary.json": b"new",
                          "demo.json": json.dumps({"tag": "new"}).encode(), "notes.txt": b"the researcher's own notes"}
    assert not (tmp_path / "demo.previous").exists() and not (tmp_path / "demo.failed").exists()


def test_a_demo_killed_mid_way_is_recovered_by_the_next_run(tmp_path):
    out = tmp_path / "demo"
    _complete_demo(tmp_path / "demo.previous", "good")  # as a SIGKILL leaves it: the good one beside ...
    (out / "flight").mkdir(parents=True)  # ... and a partial one in place
    with pytest.raises(RuntimeError), kept_until_done(out, DEMO_RECORD):
        raise RuntimeError("the next run fails too")
    assert json.loads((out / "demo.json").read_text()) == {"tag": "good"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo", "demo.failed"]
    assert (tmp_path / "demo.failed" / "flight").is_dir()  # the killed run's partial folder, beside


def test_a_first_demo_that_fails_stays_where_it_ran(tmp_path):
    out = tmp_path / "demo"
    with pytest.raises(RuntimeError), kept_until_done(out, DEMO_RECORD):
        (out / "campaign").mkdir(parents=True)
        raise RuntimeError("campaign failed")
    assert (out / "campaign").is_dir() and sorted(p.name for p in tmp_path.iterdir()) == ["demo"]


def test_the_swarm_chain_keeps_a_complete_run_when_it_fails(tmp_path):
    from ndp_cli.errors import NdpError
    from ndp_cli.pipeline.swarm import SWARM_RECORD, SwarmOptions, run_swarm

    out = tmp_path / "swarm"
    (out / "train").mkdir(parents=True)
    (out / "train" / "model.npz").write_text("good")
    (out / SWARM_RECORD).write_text("{}")
    before = _tree(out)
    with pytest.raises(NdpError):
        run_swarm(SwarmOptions(out=out, plan=tmp_path / "no_such_plan.toml"))
    assert _tree(out) == before and not (tmp_path / "swarm.previous").exists()

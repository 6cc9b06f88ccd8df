"""The evaluation's episode log: saved episodes read back as written; a last line cut short is dropped and
cut off before new lines are added; a broken line, a different evaluation or a malformed record is
refused naming it, and the file is left as it was; a new log replaces an old one."""

import json

import pytest

from act3d.errors import ConfigError, DataError
from act3d.workflows.episode_log import EpisodeLog

IDENTITY = {"model_sha256": "ab" * 32, "seed": 0, "goal_backoff": 0.0, "max_keyposes": 25}


def record(task="reach_target", seed=1_000_000, variation=0, success=True, **more):
    return {"task": task, "seed": seed, "variation": variation, "success": success, **more}


def written_log(path, entries):
    with EpisodeLog(path, IDENTITY, resume=False) as log:
        for run, rec in entries:
            log.append(run, rec)


def test_saved_episodes_read_back_per_run(tmp_path):
    path = tmp_path / "episodes.jsonl"
    entries = [(0, record(seed=1_000_000, failure=None)), (0, record(seed=1_000_001, success=False,
                                                                      failure={"category": "position"})),
               (1, record(seed=1_000_002, variation=2))]
    written_log(path, entries)
    with EpisodeLog(path, IDENTITY, resume=True) as log:
        assert log.completed(0) == [entries[0][1], entries[1][1]]
        assert log.completed(1) == [entries[2][1]] and log.completed(2) == []
        log.append(2, record(seed=1_000_050))
    with EpisodeLog(path, IDENTITY, resume=True) as log:
        assert [r["seed"] for r in log.completed(2)] == [1_000_050] and len(log.completed(0)) == 2


def test_resume_without_a_log_starts_one(tmp_path):
    with EpisodeLog(tmp_path / "out" / "episodes.jsonl", IDENTITY, resume=True) as log:
        assert log.completed(0) == []
        log.append(0, record())
    assert len((tmp_path / "out" / "episodes.jsonl").read_text().splitlines()) == 2


def test_a_last_line_cut_short_is_dropped_and_cut_off_before_appending(tmp_path):
    path = tmp_path / "episodes.jsonl"
    written_log(path, [(0, record(seed=1_000_000))])
    with open(path, "a") as f:
        f.write(json.dumps({"run": 0, "record": record(seed=1_000_001)})[:30])  # interrupted mid-write
    with EpisodeLog(path, IDENTITY, resume=True) as log:
        assert [r["seed"] for r in log.completed(0)] == [1_000_000]
        log.append(0, record(seed=1_000_001))
    lines = path.read_text().splitlines()
    assert len(lines) == 3 and all(isinstance(json.loads(line), dict) for line in lines)
    with EpisodeLog(path, IDENTITY, resume=True) as log:
        assert [r["seed"] for r in log.completed(0)] == [1_000_000, 1_000_001]


@pytest.mark.parametrize("bad, message", [
    ("{not json\n", "line 2: not valid JSON"),
    ('{"run": -1, "record": {}}\n', "line 2: 'run' must be an integer >= 0"),
    ('{"run": true, "record": {}}\n', "line 2: 'run' must be an integer >= 0"),
    ('{"run": 0, "record": []}\n', "line 2: 'record' must be an object"),
    ('{"run": 0, "record": {"task": "t", "seed": "7", "variation": 0, "success": true}}\n',
     "line 2: record field 'seed' must be int"),
    ('{"run": 0, "record": {"task": "t", "seed": 7, "variation": 0, "success": 1}}\n',
     "line 2: record field 'success' must be bool"),
])
def test_a_broken_line_is_refused_naming_it_and_the_file_is_left_as_it_was(tmp_path, bad, message):
    path = tmp_path / "episodes.jsonl"
    written_log(path, [])
    with open(path, "a") as f:
        f.write(bad + json.dumps({"run": 0, "record": record()}) + "\n")
    before = path.read_bytes()
    with pytest.raises(DataError, match=message):
        EpisodeLog(path, IDENTITY, resume=True)
    assert path.read_bytes() == before


@pytest.mark.parametrize("content, message", [
    ("", "no complete header line"),
    ('{"format": "act3d-episode-log", "format_v', "no complete header line"),
    ('{"format": "something else"}\n', "not an act3d episode log"),
    ('{"format": "act3d-episode-log", "format_version": 99, "identity": {}}\n', "format_version 99"),
])
def test_a_file_that_is_not_an_episode_log_is_refused(tmp_path, content, message):
    path = tmp_path / "episodes.jsonl"
    path.write_text(content)
    with pytest.raises(DataError, match=message):
        EpisodeLog(path, IDENTITY, resume=True)
    assert path.read_text() == content


def test_the_log_of_a_different_evaluation_is_refused_naming_the_fields(tmp_path):
    path = tmp_path / "episodes.jsonl"
    written_log(path, [(0, record())])
    before = path.read_bytes()
    other = {**IDENTITY, "goal_backoff": 0.01, "model_sha256": "cd" * 32}
    with pytest.raises(ConfigError) as e:
        EpisodeLog(path, other, resume=True)
    assert "goal_backoff 0.0 there, 0.01 here" in str(e.value) and "model_sha256" in str(e.value)
    assert "seed" not in str(e.value)
    assert path.read_bytes() == before


def test_a_new_log_replaces_an_old_one(tmp_path):
    path = tmp_path / "episodes.jsonl"
    written_log(path, [(0, record()), (0, record(seed=1_000_001))])
    with EpisodeLog(path, {**IDENTITY, "seed": 5}, resume=False) as log:
        assert log.completed(0) == []
    with EpisodeLog(path, {**IDENTITY, "seed": 5}, resume=True) as log:
        assert log.completed(0) == []


def test_with_replace_other_a_different_evaluation_starts_a_new_log(tmp_path, capsys):
    path = tmp_path / "episodes.jsonl"
    written_log(path, [(0, record())])
    other = {**IDENTITY, "goal_backoff": 0.01}
    with EpisodeLog(path, other, resume=True, replace_other=True) as log:
        assert log.completed(0) == []
        log.append(0, record(seed=1_000_007))
    assert "goal_backoff 0.0 there, 0.01 here): starting a new one" in capsys.readouterr().out
    with EpisodeLog(path, other, resume=True) as log:
        assert [r["seed"] for r in log.completed(0)] == [1_000_007]
    with EpisodeLog(path, other, resume=True, replace_other=True) as log:  # the same evaluation: resumed
        assert [r["seed"] for r in log.completed(0)] == [1_000_007]

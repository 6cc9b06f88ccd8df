"""``act3d data score``: a checkpoint's offline errors on recorded demos, per task and keypose index."""

import json

import pytest
from fixtures_train import tiny_config, write_demos

from act3d import cli
from act3d.train.loop import train
from act3d.workflows.demo_scores import SCORES_FILE, score_demos


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    folder = tmp_path_factory.mktemp("score")
    train_file = write_demos(folder / "train.hdf5", n=4)
    held_out = write_demos(folder / "held_out.hdf5", n=2, task="lift_box")
    result = train(tiny_config(train_file, folder / "run", "optim.steps=2"))
    return folder, result, held_out


def test_scores_every_keypose_of_the_held_out_demos(trained, capsys):
    folder, result, held_out = trained
    scores = score_demos(folder / "run", [held_out])
    m = scores["metrics"]
    assert scores["samples"] == 2 * 5 and scores["checkpoint"].endswith("pretrained_model")
    for k in range(5):  # each synthetic demo has 5 keyposes
        assert 0 <= m[f"lift_box/keypose{k}/position_within_5mm"] <= m[f"lift_box/keypose{k}/position_within_2cm"] <= 1
        assert m[f"lift_box/keypose{k}/position_error"] > 0
    assert m["lift_box/position_error"] == pytest.approx(m["position_error"])
    # the command prints the same numbers and writes them (read back equal)
    assert cli.main(["data", "score", str(folder / "run"), str(held_out), "--out", str(folder / "scores")]) == 0
    printed = capsys.readouterr().out
    assert "| lift_box keypose 4 |" in printed and f"| all | {m['position_error'] * 100:.2f} |" in printed
    assert json.loads((folder / "scores" / SCORES_FILE).read_text()) == scores
    # refinement passes change the prediction and are recorded
    refined = score_demos(folder / "run", [held_out], refine_passes=2)
    assert refined["refine_passes"] == 2 and scores["refine_passes"] == 0
    assert refined["metrics"]["position_error"] != m["position_error"]
    assert "position_error_stage6" in refined["metrics"] and "position_error_stage3" not in m
    # so do the inference ghost points (the default is the config's evaluation count)
    denser = score_demos(folder / "run", [held_out], num_ghost_points=3 * scores["num_ghost_points"])
    assert scores["num_ghost_points"] == 300  # tiny_config's num_ghost_points_eval
    assert denser["num_ghost_points"] == 3 * scores["num_ghost_points"]
    assert denser["metrics"]["position_error"] != m["position_error"]


def test_bad_input_names_the_problem(trained, tmp_path, capsys):
    folder, _, _ = trained
    other_size = write_demos(tmp_path / "big.hdf5", n=1, size=96)
    assert cli.main(["data", "score", str(folder / "run"), str(other_size)]) == 2
    assert "demos: images are 96x96, the checkpoint was trained at 64x64" in capsys.readouterr().err
    assert cli.main(["data", "score", str(tmp_path / "nowhere"), str(other_size)]) == 2
    assert "no config.json" in capsys.readouterr().err
    assert cli.main(["data", "score", str(folder / "run"), str(tmp_path / "missing.hdf5")]) == 2
    assert "missing.hdf5" in capsys.readouterr().err
    assert cli.main(["data", "score", str(folder / "run"), str(other_size), "--batch-size", "0"]) == 2
    assert "--batch-size" in capsys.readouterr().err
    assert cli.main(["data", "score", str(folder / "run"), str(other_size), "--refine-passes", "-1"]) == 2
    assert "refine_passes=-1" in capsys.readouterr().err
    assert cli.main(["data", "score", str(folder / "run"), str(other_size), "--ghost-points", "2"]) == 2
    assert "--ghost-points=2: must be >= 3" in capsys.readouterr().err

import json

from act3d.cli import main


def test_model_summary_and_smoke_print_json(tmp_path, capsys):
    cfg = tmp_path / "model.json"
    cfg.write_text(json.dumps({"model": {"backbone": "none", "language": "none", "embedding_dim": 24, "num_heads": 2,
                                         "num_ghost_points_eval": 300}}))
    assert main(["model", "summary", "--config", str(cfg)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["trainable_parameters"] > 0 and summary["config"]["embedding_dim"] == 24
    assert main(["model", "smoke", "--config", str(cfg), "--cameras", "1", "--image-size", "64"]) == 0
    smoke = json.loads(capsys.readouterr().out)
    assert smoke["loss"]["total"] > 0 and len(smoke["predicted_position"]) == 3


def test_bad_model_config_is_reported_with_the_field(tmp_path, capsys):
    cfg = tmp_path / "model.json"
    cfg.write_text(json.dumps({"embedding_dims": 24}))
    assert main(["model", "summary", "--config", str(cfg)]) == 2
    assert "embedding_dims" in capsys.readouterr().err

"""The training and model configs: named configs, overrides, and bad configs rejected by field before any work."""

import json
from pathlib import Path

import pytest
from fixtures_train import tiny_config, write_demos

from act3d.model import Act3DConfig
from act3d.train.config import ConfigError, TrainConfig, apply_overrides, load_train_config
from act3d.train.loop import train


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return write_demos(tmp_path_factory.mktemp("data") / "demos.hdf5")


@pytest.mark.parametrize("name", ["cpu-quickstart", "paper-single-task", "paper-multi-task"])
def test_named_configs_load_and_validate(name):
    config = load_train_config(name)
    assert config.optim.weight_decay == 5e-4  # the paper's AdamW (lr 1e-4; the short CPU run uses more)
    assert config.optim.lr == (5e-4 if name == "cpu-quickstart" else 1e-4)
    if name == "paper-multi-task":
        m = config.model
        assert (m.embedding_dim, m.backbone, m.language) == (120, "clip_rn50", "clip")
        assert config.data.cameras == ["front", "left_shoulder", "right_shoulder", "wrist"]
        assert tuple(config.data.image_size) == (256, 256)
    if name == "paper-single-task":
        assert config.model.embedding_dim == 60 and config.data.cameras == ["left_shoulder", "right_shoulder", "wrist"]
    if name == "cpu-quickstart":
        assert config.data.feature_cache and not config.data.augment


def test_cpu_benchmark_is_the_quickstart_config_with_the_benchmark_settings():
    """``cpu-benchmark`` is the recipe of the README's whole-benchmark run: ``cpu-quickstart`` with a
    per-process batch of 4 (``--procs 2``: global 8), 10,000 steps, the finer rotary scale, the
    sharper last stage, 2 inference refinement passes, per-stage anchor noise in training (6 cm for stage 1,
    1.5 cm for stage 2), token normalisation, rotation as 72 Euler-angle bins per angle (rotation loss weight 1),
    an 87-minute training budget and validation every 2,500 steps, nothing else."""
    from dataclasses import asdict

    named = asdict(load_train_config("cpu-benchmark"))
    spelled = asdict(load_train_config("cpu-quickstart", [
        "optim.batch_size=4", "optim.steps=10000", "model.position_scale=200",
        "model.target_temperature=0.01,0.01,0.0025", "model.refine_passes=2", "model.anchor_noise=0.06,0.015",
        "model.token_norm=true", "model.rotation_bins=72", "model.rotation_loss_weight=1", "optim.minutes=87",
        "log.val_every=2500", "output_dir=outputs/cpu-benchmark"]))
    assert named == spelled
    assert named["model"]["target_temperature"] == (0.01, 0.01, 0.0025)
    assert named["model"]["anchor_noise"] == (0.06, 0.015)


def test_overrides_and_round_trip(tmp_path):
    config = load_train_config("paper-single-task", ["optim.lr=3e-4", "model.embedding_dim=120",
                                                     "data.paths=a.hdf5,b.hdf5", "data.keyposes_per_item=null",
                                                     "model.ball_diameters=[0.2,0.05]", "output_dir=runs/x"])
    assert config.optim.lr == 3e-4 and config.model.embedding_dim == 120
    assert config.data.paths == ["a.hdf5", "b.hdf5"] and config.model.ball_diameters == (0.2, 0.05)
    assert config.output_dir == "runs/x"
    back = TrainConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert back == config
    # a TOML file by path works too; a partial file is merged over the defaults
    toml = tmp_path / "mine.toml"
    toml.write_text('seed = 3\n[optim]\nschedule = "cosine"\nwarmup_steps = 10\n[model]\nembedding_dim = 48\n')
    config = load_train_config(toml, ["optim.steps=100"])
    assert (config.seed, config.optim.schedule, config.optim.warmup_steps, config.model.embedding_dim) == (
        3, "cosine", 10, 48)
    assert config.optim.steps == 100 and config.optim.lr == 1e-4


@pytest.mark.parametrize("override, field", [
    ("optim.lrr=1", "optim.lrr"),
    ("model.embeding_dim=60", "model.embeding_dim"),
    ("colour=red", "colour"),
    ("optim.batch_size=big", "optim.batch_size"),
    ("optim.batch_size=2.5", "optim.batch_size"),
    ("data.augment=1", "data.augment"),
    ("model.embedding_dim=61", "embedding_dim"),
    ("model.backbone=vgg", "model.backbone"),
    ("data.image_size=[100,100]", "data.image_size"),
    ("data.val_fraction=1.5", "data.val_fraction"),
    ("optim.bf16=maybe", "optim.bf16"),
    ("optim.schedule=linear", "optim.schedule"),
    ("data.sample_by=task", "data.sample_by"),
    ("model.token_colour=yes", "model.token_colour"),
    ("data.feature_cache=true", "data.feature_cache"),  # with augmentation on: rejected
    ("optim.lr.x=1", "optim.lr"),
    # options that were tried and removed: refused unless switched off (act3d.typed_config.TypedConfig.RETIRED)
    ("data.keypose_focus=0.25", "data.keypose_focus=0.25: this option was removed"),
    ("data.task_weights.reach_target=2", "data.task_weights={'reach_target': 2}: this option was removed"),
    ("model.token_colour_cells=2", "model.token_colour_cells=2: this option was removed"),
    ("model.regress_offset=true", "model.regress_offset=True: this option was removed"),
    ("model.ghost_at_gripper=true", "model.ghost_at_gripper=True: this option was removed"),
])
def test_bad_values_are_rejected_naming_the_field(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_train_config("paper-single-task", [override])


def test_messages_name_the_dotted_field_and_the_value():
    def message(*overrides):
        with pytest.raises(ConfigError) as err:
            load_train_config("paper-single-task", list(overrides))
        return str(err.value)

    assert message('model.num_heads="x"') == "model.num_heads='x': input should be a valid integer"
    assert message("data.cameras=[1]") == "data.cameras[0]=1: input should be a valid string"
    assert message("optim.lrr=1").startswith("unknown config field optim.lrr (known in optim: lr, weight_decay,")
    assert message("model.embedding_dim=61").startswith("model.embedding_dim=61: must be a positive multiple of 6")
    assert message("model.workspace_lower=[0,0]") == "model.workspace_lower[2]: field required"
    assert message("model=3") == "model=3: input should be an object"


@pytest.mark.parametrize("field, commas, listed, expected", [
    ("data.paths", "a.hdf5,b.hdf5", '["a.hdf5","b.hdf5"]', ["a.hdf5", "b.hdf5"]),
    ("data.val_paths", "c.hdf5", '["c.hdf5"]', ["c.hdf5"]),
    ("data.cameras", "front,wrist", '["front","wrist"]', ["front", "wrist"]),
    ("data.image_size", "128,96", "[128,96]", (128, 96)),
    ("data.scale_range", "0.9,1.1", "[0.9,1.1]", (0.9, 1.1)),
    ("model.ball_diameters", "0.16,0.04", "[0.16,0.04]", (0.16, 0.04)),
    ("model.workspace_lower", "-1,-1,0", "[-1,-1,0]", (-1.0, -1.0, 0.0)),
    ("model.workspace_upper", "1,1,2", "[1,1,2]", (1.0, 1.0, 2.0)),
])
def test_every_list_field_takes_a_list_or_comma_separated_values(field, commas, listed, expected):
    section, name = field.split(".")
    for text in (commas, listed):
        assert getattr(getattr(load_train_config("paper-single-task", [f"{field}={text}"]), section), name) == expected


def test_comma_separated_values_are_checked_item_by_item():
    config = load_train_config("paper-single-task", ["model.num_stages=4", "model.ball_diameters=0.16,0.04,0.01"])
    assert config.model.ball_diameters == (0.16, 0.04, 0.01)
    with pytest.raises(ConfigError, match=r"^model\.ball_diameters\[1\]='x': input should be a valid number"):
        load_train_config("paper-single-task", ["model.ball_diameters=0.16,x"])
    with pytest.raises(ConfigError, match=r"^data\.image_size\[0\]=1\.5: input should be a valid integer"):
        load_train_config("paper-single-task", ["data.image_size=1.5,2"])


def test_saved_configs_load_back_equal(tmp_path):
    config = load_train_config("cpu-quickstart", ["model.num_heads=6", "data.cameras=front,wrist"])
    config.save(tmp_path / "train_config.json")
    assert TrainConfig.from_dict(json.loads((tmp_path / "train_config.json").read_text())) == config
    config.model.save(tmp_path / "config.json")
    assert Act3DConfig.load(tmp_path / "config.json") == config.model


@pytest.mark.parametrize("name", ["cpu-quickstart", "cpu-benchmark", "cpu-peract18"])
def test_shipped_model_configs_still_load(name):
    path = Path(__file__).resolve().parents[1] / "pretrained" / name / "config.json"
    config = Act3DConfig.load(path)
    saved, loaded = json.loads(path.read_text()), config.to_dict()
    retired = {k: v for k, v in saved.items() if k in Act3DConfig.RETIRED}  # removed options, saved switched off
    assert all(v == Act3DConfig.RETIRED[k][0] for k, v in retired.items())
    saved = {k: v for k, v in saved.items() if k not in retired}
    assert {k: loaded[k] for k in saved} == saved  # every other saved field read back unchanged
    defaults = Act3DConfig().to_dict()
    assert {k: loaded[k] for k in loaded if k not in saved} == {k: defaults[k] for k in loaded if k not in saved}
    assert isinstance(config.workspace_lower, tuple) and config.extra["image_size"] == [128, 128]


def test_ghost_point_counts_default_to_the_config_and_need_one_per_stage():
    config = Act3DConfig(num_ghost_points_train=900, num_ghost_points_eval=3000)  # three stages
    assert config.checked_num_ghost_points(None) == 3000
    assert config.checked_num_ghost_points(None, training=True) == 900
    assert config.checked_num_ghost_points(3) == 3
    for count in (2, 0, -10):  # 0 is refused, not read as "the config's count"
        with pytest.raises(ConfigError, match=rf"^--ghost-points={count}: must be >= 3 \(at least one per stage"):
            config.checked_num_ghost_points(count, name="--ghost-points")
    with pytest.raises(ConfigError, match=r"^num_ghost_points_eval=2: must be >= 3"):
        Act3DConfig(num_ghost_points_eval=2).validate()
    with pytest.raises(ConfigError, match=r"^num_ghost_points_train=1: must be >= 2"):
        Act3DConfig(num_ghost_points_train=1, num_stages=2, ball_diameters=[0.08]).validate()


def test_model_config_json_is_checked_by_field():
    with pytest.raises(ConfigError, match="unknown config field num_ghost_points_evals"):
        Act3DConfig.from_dict({"num_ghost_points_evals": 3})
    with pytest.raises(ConfigError, match=r"^ball_diameters\[0\]='0.16': input should be a valid number"):
        Act3DConfig.from_dict({"ball_diameters": ["0.16"], "num_stages": 2})
    with pytest.raises(ConfigError, match=r"^backbone_pretrained='yes'"):
        Act3DConfig.from_dict({"backbone_pretrained": "yes"})


def test_unknown_named_config():
    with pytest.raises(FileNotFoundError, match="cpu-quickstart"):  # the message lists the known names
        load_train_config("no-such-config")
    with pytest.raises(ConfigError, match="expected section.field=value"):
        apply_overrides({}, ["optim.lr"])


def test_data_problems_are_rejected_before_any_work(tmp_path, demos):
    out = tmp_path / "out"

    def rejected(config, field):
        with pytest.raises(ConfigError, match=field.replace(".", r"\.").replace("[", r"\[")):
            train(config)
        assert not out.exists()  # nothing written: no output folder, no cache, no model built

    rejected(tiny_config(tmp_path / "missing.hdf5", out), "data.paths[0]")
    rejected(tiny_config(demos, out, f"data.val_paths={tmp_path / 'nope.hdf5'}"), "data.val_paths[0]")
    rejected(tiny_config(demos, out, "data.image_size=[128,128]"), "data.image_size")
    rejected(tiny_config(demos, out, "data.cameras=front,wrist"), "data.cameras")
    # explicit bounds imply auto_bounds=false; the synthetic gripper reaches z ~ 0.08 .. 0.42 m
    rejected(tiny_config(demos, out, "model.workspace_lower=[-1,-1,0.2]", "model.workspace_upper=[2,2,2]"),
             "model.workspace_lower")
    rejected(tiny_config(demos, out, "model.workspace_lower=[-1,-1,0]", "model.workspace_upper=[2,2,0.3]"),
             "model.workspace_upper")
    rejected(tiny_config(demos, out, "data.val_fraction=0.1"), "data.val_fraction")  # 4 demos: none held out


def test_explicit_bounds_are_kept_and_auto_bounds_follow_the_data(tmp_path, demos):
    explicit = tiny_config(demos, tmp_path / "a", "model.workspace_lower=[-1,-1,-1]", "model.workspace_upper=[2,2,2]")
    assert explicit.data.auto_bounds is False
    from act3d.data.bounds import compute_bounds
    from act3d.train.training_data import prepare_data

    prepare_data(explicit)
    assert explicit.model.workspace_lower == (-1.0, -1.0, -1.0)
    auto = tiny_config(demos, tmp_path / "b", "data.bounds_margin=0.05")
    prepare_data(auto)
    expected = compute_bounds(demos, margin=0.05)
    assert auto.model.workspace_lower == pytest.approx(expected.lower.tolist())
    assert auto.model.extra["cameras"] == ["front", "left"] and auto.model.extra["image_size"] == [64, 64]


def test_a_saved_config_with_removed_options_switched_off_loads_as_before():
    """Checkpoints saved before an option was removed hold it at its off value: they load, to the same config."""
    old = {**Act3DConfig().to_dict(), "regress_offset": False, "ghost_at_gripper": False, "token_colour_cells": 1}
    assert Act3DConfig.from_dict(old) == Act3DConfig()
    train_old = TrainConfig().to_dict()
    train_old["data"].update(task_weights={}, keypose_focus=None)
    train_old["model"].update(regress_offset=False)
    assert TrainConfig.from_dict(train_old) == TrainConfig()
    with pytest.raises(ConfigError, match="regress_offset=True: this option was removed"):
        Act3DConfig.from_dict({**old, "regress_offset": True})

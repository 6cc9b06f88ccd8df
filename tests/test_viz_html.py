"""act3d.viz.scene_html / html / traces / demo_viz without a browser: what the figure holds, that the
page is self-contained (plotly.js inlined, nothing fetched), and that malformed input is rejected."""

import re

import numpy as np
import pytest
from fixtures_data import camera, make_demo, render

from act3d import geometry
from act3d.data.store import DemoReader, DemoWriter
from act3d.types import CameraObservation, Keypose, Observation
from act3d.viz.demo_viz import demo_figure, keypose_strip, write_demo_viz
from act3d.viz.scene_html import scene_figure, write_scene_html

WORKSPACE = ((0.0, -0.4, 0.0), (1.0, 0.5, 0.6))
DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # fingers pointing down


def observation(instruction: str = "lift the box") -> Observation:
    views = {}
    for name in ("front", "left"):
        K, T = camera(name, 32)
        rgb, depth = render(K, T, 32)
        views[name] = CameraObservation(rgb, depth, K, T)
    return Observation(views, instruction, np.array([0.3, -0.1, 0.4]), DOWN, 1.0)


def stages(n: int = 50, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [{"ghost_points": rng.uniform(0, 0.5, (n, 3)), "scores": rng.normal(size=n),
             "selected": rng.uniform(0, 0.5, 3)} for _ in range(3)]


def prediction() -> Keypose:
    return Keypose(np.array([0.5, 0.1, 0.1]), DOWN, False, info={"stages": stages()})


def test_scene_figure_holds_every_layer():
    truth = Keypose(np.array([0.5, 0.1, 0.08]), geometry.yaw_quat(0.3), True)
    fig = scene_figure(observation(), prediction(), truth, WORKSPACE, max_points=500)
    names = [t.name for t in fig.data]
    for expected in ["scene", "workspace", "current gripper", "true keypose", "predicted keypose"]:
        assert expected in names
    for i in range(3):
        ghosts = next(t for t in fig.data if t.name == f"stage {i} ghost points")
        scores = prediction().info["stages"][i]["scores"]
        assert len(ghosts.x) == 50 and np.allclose(sorted(ghosts.marker.color), sorted(scores))
        assert f"stage {i} selected" in names
    scene = fig.data[names.index("scene")]
    assert 0 < len(scene.x) <= 500
    lo, hi = np.array(WORKSPACE[0]) - 0.2, np.array(WORKSPACE[1]) + 0.2  # default crop margin
    pts = np.stack([scene.x, scene.y, scene.z], axis=1)
    assert np.all((pts >= lo) & (pts <= hi))
    assert "% of the scene points (over 0.2 m outside the workspace) hidden" in fig.layout.title.text
    box = fig.data[names.index("workspace")]
    assert sum(v is None for v in box.x) == 12  # 12 edges, one gap after each


def test_a_misplaced_workspace_does_not_hide_the_scene():
    far = ((5.0, 5.0, 5.0), (6.0, 6.0, 6.0))
    fig = scene_figure(observation(), prediction(), workspace=far, max_points=500)
    scene = fig.data[0]
    assert len(scene.x) == 500 and "every scene point lies outside the workspace" in fig.layout.title.text


def test_page_is_self_contained_and_escapes_the_instruction(tmp_path):
    path = write_scene_html(tmp_path / "scene.html", observation("put <b>it</b> & go"), prediction(), None, WORKSPACE)
    text = path.read_text()
    assert len(text) > 3_000_000  # plotly.js is inlined
    assert not re.search(r"<script[^>]*\bsrc=", text)  # no external script
    assert not re.search(r"<link[^>]*\bhref=", text)
    assert "put &lt;b&gt;it&lt;/b&gt; &amp; go" in text and "put <b>it</b>" not in text


def test_scene_without_stages_or_truth_still_draws():
    fig = scene_figure(observation(), Keypose(np.array([0.5, 0.1, 0.1]), DOWN, True))
    names = [t.name for t in fig.data]
    assert "predicted keypose" in names and not any("ghost" in n for n in names) and "workspace" not in names


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda o, p: setattr(o, "cameras", {}), r"observation\.cameras"),
        (lambda o, p: setattr(o.cameras["front"], "depth", np.zeros((3, 3))), r"cameras\['front'\]\.depth"),
        (lambda o, p: setattr(o, "ee_quat", np.ones(4)), r"ee_quat"),
        (lambda o, p: setattr(p, "position", np.ones(2)), r"predicted\.position"),
        (lambda o, p: p.info["stages"][1].update(scores=np.zeros(3)), r"stages'\]\[1\]\['scores'\]"),
        (lambda o, p: p.info["stages"][0].update(ghost_points=np.zeros((4, 2))), r"\[0\]\['ghost_points'\]"),
    ],
)
def test_malformed_input_is_rejected_by_name(change, field):
    obs, pred = observation(), prediction()
    change(obs, pred)
    with pytest.raises(ValueError, match=field):
        scene_figure(obs, pred, workspace=WORKSPACE)


def test_bad_workspace_is_rejected():
    with pytest.raises(ValueError, match="workspace"):
        scene_figure(observation(), prediction(), workspace=((0, 0, 1), (1, 1, 0)))


@pytest.fixture
def demo_file(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo())
    return path


def test_demo_figure_draws_the_keypose_path(demo_file):
    with DemoReader(demo_file) as reader:
        view = reader[0]
        fig = demo_figure(view, max_points=400)
        strip = keypose_strip(view, tile_height=64)
        demo = view.load()
    path = next(t for t in fig.data if t.name == "keypose path")
    steps = np.concatenate([[0], demo.keypose_indices])
    assert np.allclose(np.stack([path.x, path.y, path.z], 1), demo.ee_position[steps])
    assert list(path.text) == ["start", "k0", "k1", "k2", "k3", "k4"]
    assert strip.dtype == np.uint8 and strip.ndim == 3
    assert strip.shape[0] >= 2 * 64 and strip.shape[1] >= 6 * 64  # 2 cameras x (step 0 + 5 keyposes)


def test_write_demo_viz_writes_page_and_strip(demo_file, tmp_path):
    out = write_demo_viz(demo_file, 0, tmp_path / "viz")
    assert out.html.name == "demo_0.html" and out.strip.name == "demo_0_keyposes.png"
    assert "data:image/png;base64," in out.html.read_text()
    with pytest.raises(ValueError, match="demo: 3 out of range"):
        write_demo_viz(demo_file, 3, tmp_path / "viz")

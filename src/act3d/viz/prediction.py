"""Run a policy on one observation and write what it did: the interactive page (``scene.html``) and
one PNG per camera (``<camera>.png``) with the predicted and true positions projected.

The observation can come from a demo file (:mod:`act3d.viz.demo_sample`) or from a live simulator
episode (``SimEnv.reset(...)`` returns an :class:`Observation`); nothing here imports the model: the
policy is anything with ``predict_batch(observations, with_stages=True)``, such as
:class:`act3d.policy.Act3DPolicy`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from act3d.types import Keypose, Observation
from act3d.viz.checks import VizError, check_observation
from act3d.viz.project import prediction_images, save_png
from act3d.viz.scene_html import write_scene_html


@dataclass
class PredictionViz:
    """keypose: the policy's prediction (with per-stage ghost points in ``info["stages"]``);
    html: the page; images: camera name -> PNG path."""

    keypose: Keypose
    html: Path
    images: dict[str, Path]


def policy_workspace(policy) -> tuple | None:
    """(lower, upper) of ``policy.model.config`` when the policy has one (Act3DPolicy), else None."""
    config = getattr(getattr(policy, "model", None), "config", None)
    if config is None or not hasattr(config, "workspace_lower"):
        return None
    return tuple(config.workspace_lower), tuple(config.workspace_upper)


def visualize_prediction(
    policy,
    obs: Observation,
    out_dir: str | Path,
    truth: Keypose | None = None,
    workspace: tuple | None = None,
    max_points: int = 30000,
    notes: list[str] = (),
) -> PredictionViz:
    """Predict a keypose for ``obs`` and write ``out_dir/scene.html`` and ``out_dir/<camera>.png``.

    truth: the ground-truth keypose, drawn beside the prediction when given. workspace: (lower (3,),
    upper (3,)) metres; default: the policy model's configured workspace. notes: plain-text lines
    for the page (e.g. where the observation came from)."""
    check_observation(obs)
    if not hasattr(policy, "predict_batch"):
        raise VizError(f"policy: expected an object with predict_batch(), got {type(policy).__name__}")
    keypose = policy.predict_batch([obs], with_stages=True)[0]
    out_dir = Path(out_dir)
    page = write_scene_html(out_dir / "scene.html", obs, keypose, truth,
                            workspace if workspace is not None else policy_workspace(policy), max_points, notes)
    images = {cam: save_png(img, out_dir / f"{cam}.png")
              for cam, img in prediction_images(obs, keypose, truth).items()}
    return PredictionViz(keypose, page, images)

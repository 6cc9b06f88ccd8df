"""Looking at what a policy sees and predicts, and at demonstrations.

- :mod:`act3d.viz.gripper`     parallel-jaw gripper wireframe posed by a keypose (numpy)
- :mod:`act3d.viz.project`     markers and grippers projected onto camera images; ``annotate_frame``
                               for evaluation videos (numpy + Pillow, no model, no plotly)
- :mod:`act3d.viz.traces`      plotly traces: point cloud, ghost points, grippers, workspace box, path
- :mod:`act3d.viz.html`        self-contained HTML pages (plotly.js inlined: works offline)
- :mod:`act3d.viz.scene_html`  the interactive page for one observation and prediction
- :mod:`act3d.viz.prediction`  run a policy on one observation and write the page + one PNG per camera
- :mod:`act3d.viz.demo_sample` (Observation, ground-truth Keypose) pairs from a demo file
- :mod:`act3d.viz.demo_viz`    ``act3d data viz``: a demo's keypose path and image strip (no model)

The ``act3d viz`` command is :mod:`act3d.cli.viz`. Submodules are imported explicitly, so importing this
package stays cheap (no torch, no plotly).
"""

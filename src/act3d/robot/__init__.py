"""Running a policy on a robot: the wire format, real sensors, the server, the client, the control loop,
camera calibration and demo recording.

- :mod:`act3d.robot.wire`         msgpack messages with numpy arrays; request / response schema
- :mod:`act3d.robot.sensors`      depth units, hand-eye extrinsics, crop / fit to the model, workspace check
- :mod:`act3d.robot.client`       ``PolicyClient``: talk to ``act3d serve`` from the robot's computer
- :mod:`act3d.robot.serve`        ``PolicyServer``: a policy behind a WebSocket
- :mod:`act3d.robot.control_loop` ``run_episode``: observe -> predict -> move, with safety checks
- :mod:`act3d.robot.calibration`  hand-eye calibration from ChArUco images (OpenCV) and the calibration file
- :mod:`act3d.robot.recording`    ``record``: demonstrations from a robot, keyposes marked or found by the rule

``wire``, ``sensors``, ``client``, ``control_loop``, ``recording`` and reading a calibration file need only
numpy, msgpack and websockets (no torch): ``pip install 'act3d[client]'`` on the robot's computer
(``docs/robot.md``; recording also writes HDF5 with h5py, calibrating needs ``act3d[calibrate]``). ``serve``
needs the model.
"""

"""Running a policy on a real robot (the simulator's stand-in for one: :mod:`act3d.sim.sim_robot`): the wire
format, real sensors, the server, the client, the control loop, camera calibration and demo recording.

- :mod:`act3d.real_robot.wire`             msgpack messages with numpy arrays; request / response schema
- :mod:`act3d.real_robot.sensors`          depth units, hand-eye extrinsics, crop / fit to the model, workspace check
- :mod:`act3d.real_robot.client`           ``PolicyClient``: talk to ``act3d serve`` from the robot's computer
- :mod:`act3d.real_robot.serve`            ``PolicyServer``: a policy behind a WebSocket
- :mod:`act3d.real_robot.control_loop`     ``run_episode``: observe -> predict -> move, with safety checks
- :mod:`act3d.real_robot.calibration`      hand-eye calibration from ChArUco images (OpenCV) and the calibration file
- :mod:`act3d.real_robot.operator_demos`   ``record``: demonstrations from a robot, keyposes marked or found by the rule

``wire``, ``sensors``, ``client``, ``control_loop``, ``operator_demos`` and reading a calibration file need only
numpy, msgpack and websockets (no torch): ``pip install 'act3d[client]'`` on the robot's computer
(``docs/robot.md``; recording demos also writes HDF5 with h5py, calibrating needs ``act3d[calibrate]``). ``serve``
needs the model.
"""

"""Running a policy on a robot: the wire format, real sensors, the server, the client and the control loop.

- :mod:`act3d.robot.wire`         msgpack messages with numpy arrays; request / response schema
- :mod:`act3d.robot.sensors`      depth units, hand-eye extrinsics, crop / fit to the model, workspace check
- :mod:`act3d.robot.client`       ``PolicyClient``: talk to ``act3d serve`` from the robot's computer
- :mod:`act3d.robot.serve`        ``PolicyServer``: a policy behind a WebSocket
- :mod:`act3d.robot.control_loop` ``run_episode``: observe -> predict -> move, with safety checks

``wire``, ``sensors``, ``client`` and ``control_loop`` need only numpy, msgpack and websockets (no torch):
``pip install 'act3d[client]'`` on the robot's computer (``docs/robot.md``). ``serve`` needs the model.
"""

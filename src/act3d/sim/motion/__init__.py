"""Moving the arm to a keypose: inverse kinematics, the motion planner, joint tracking and the keypose
executor that chains them (IK on the grip site, a straight line first, else RRTConnect in joint space with
MuJoCo collision checks, then a joint-position controller tracks the path).

- :mod:`act3d.sim.motion.ik`          damped QP inverse kinematics on the grip site
- :mod:`act3d.sim.motion.planner`     straight line, joint line or RRTConnect (OMPL); ``PlannerConfig``
- :mod:`act3d.sim.motion.controller`  joint tracking and the gripper; ``ControlConfig``
- :mod:`act3d.sim.motion.executor`    ``KeyposeExecutor``: one keypose -> ``ExecutionResult``
"""

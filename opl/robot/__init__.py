"""The robot stage of OPL: tool path (world, mm) -> joint path -> timed joint trajectory -> simulated
execution, for the ABB IRB 52 paint robot with a spray gun (robots/irb52/irb52.urdf).

Units: mm, s, rad, as in the rest of OPL; metres appear only where PyBullet and the URDF are touched.
Modules: model (limits and geometry constants), kinematics (FK/IK of poses), joint_path (tool path ->
JointPath), trajectory (JointTrajectory and its sampling), stroke_timing (toppra strokes), gun_off
(gun-off moves and their clearance retries), timing (JointPath -> JointTrajectory), moves (ruckig move
chains through waypoints), collision (clearance to part and floor),
execution (PyBullet replay -> ExecutionLog), trajectory_csv (CSV read/write), bullet (the PyBullet
world: the only place mm become m), synthetic (flat rasters for tests and benchmarks).

Pipeline: solve_toolpath(robot, toolpath) -> JointPath; time_joint_path(robot, joint_path) ->
JointTrajectory (time_joint_path(..., part_mesh=mesh) also re-plans gun-off moves that hit the part);
check_collisions(robot, t, q, part_mesh); execute(robot, trajectory, part_mesh) ->
ExecutionLog; write_trajectory_csv / write_execution_csv / read_trajectory_csv.
"""

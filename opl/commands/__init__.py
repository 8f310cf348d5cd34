"""The `opl` subcommands: one module each, with `add_parser(sub)` and `run(args)`."""


def import_stages() -> None:
    """Import the modules of every stage (the robot's are imported when first used)."""
    from opl.robot import collision, execution, gun_off, joint_path, kinematics  # noqa: F401
    from opl.robot import stroke_timing, timing, trajectory  # noqa: F401
    from opl.review import plots, render  # noqa: F401
    from opl.run import outputs  # noqa: F401

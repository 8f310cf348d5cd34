"""OPL: offline programming for spray-painting robots.

Units inside the package: millimetres, seconds, radians; film thickness in mm, deposition rate in mm/s,
flux in mm^3/s. Degrees and metres appear only at the edges (scene files, URDF, PyBullet), converted once.

The pipeline, at the package's face (imported when first used, so that `import opl` stays light):

    scene = opl.load_scene("scenes/panel.toml")      # opl.scene.Scene
    planned = opl.plan(scene)                         # opl.planning.planner.Plan: patches, strokes, tool path
    result = opl.run_scene(scene)                     # opl.run.pipeline.RunResult: every stage's value
    again = opl.replay(scene, result.trajectory, result.robot)   # execute and coat a given program

The folders follow the stages: gun/ (deposition models, spacing), geometry/ (part, curvature, rays,
visibility), robot/ (model, kinematics, joint path, timing, execution, collisions), io/ (atomic files, trajectory CSV),
studies/ (the paper's corner models), planning/ (patches, rasters, edges, order, the planner), coating/
(the film engine), review/ (report, plots, recording), run/ (the orchestrator and its outputs),
commands/ (the `opl` command).
"""

__version__ = "0.1.0"

#: name -> (module, attribute) of the public API, imported on first access (PEP 562).
_API = {
    "load_scene": ("opl.scene", "load_scene"),
    "plan": ("opl.planning.planner", "plan"),
    "run_scene": ("opl.run.pipeline", "run_scene"),
    "replay": ("opl.run.pipeline", "replay"),
    "RunResult": ("opl.run.pipeline", "RunResult"),
    "OplError": ("opl.errors", "OplError"),
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'opl' has no attribute {name!r}")
    import importlib

    module, attr = _API[name]
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))

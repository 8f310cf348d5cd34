"""OPL: offline programming for spray-painting robots.

Units inside the package: millimetres, seconds, radians; film thickness in mm, deposition rate in mm/s,
flux in mm^3/s. Degrees and metres appear only at the edges (scene files, URDF, PyBullet), converted once.
"""

__version__ = "0.1.0"

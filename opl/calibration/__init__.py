"""Gun calibration from measured stripes (issue 18): fit a gun model to film profiles across test strokes.

A stripe is one straight stroke at constant speed v across a flat plate normal to the gun at standoff H,
with the gun's long footprint axis at an angle to the across-stroke direction (0: across, the project's
convention; 90: along), and the film measured at offsets x across it. The forward model
(`opl.calibration.profile`) is the project's own deposition law integrated along the stroke,
T(x) = (1/v) int q dy, at the standoff by the project's standoff law (`opl.scene.gun_at_standoff`:
footprint x H/H0, same flux). `opl.calibration.fit` fits every stripe at once by bounded least squares,
gives standard errors from the Jacobian, compares models by AIC/BIC and says which parameters the
stripes cannot separate. `opl.calibration.gun_file` writes the result as a gun file a scene reads.

Units: mm, s, rad inside (degrees only in the CSV and the reports); films in mm.
"""

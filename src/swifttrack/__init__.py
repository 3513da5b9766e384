"""SwiftTrack: fast RGB 6D object tracking between pose-estimator updates.

Units inside the package: millimetres for lengths, pixels for image coordinates,
radians for angles (degrees only at the config boundary).
"""

__version__ = "0.1.0"

"""The procedural demo animation, its parts and the virtual range scanner.

* :mod:`.animation`: procedural test data with ground truth: an animated
  source creature and a target; ``CreatureShape``, ``Motion``, ``RestSample``,
  ``rest_sample``, ``barycentric``, ...
* :mod:`.parts`: a dissimilar demo pair with ground truth: a horse-like source
  onto an elephant-like target; ``Bone``, ``Skeleton``, ``Gait``,
  ``PartsDemo``, ``part_of``, ...
* :mod:`.scanner`: a virtual range scanner: pinhole cameras, first-hit ray
  casting, depth noise; ``Camera``, ``ScanResult``, ``default_cameras``,
  ``ring_cameras``, ``scan``, ...
"""

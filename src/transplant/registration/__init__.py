"""Sec. 3: pre-alignment and registration of the reference frame onto the target.

* :mod:`.diagnose`: why a registration found no correspondence: inverted
  normals, a scale mismatch, or no overlap; ``Diagnosis``,
  ``diagnose_pruning``.
* :mod:`.prealign`: rigid (similarity) pre-alignment of a source shape onto a
  target shape; ``PrealignResult``, ``PrealignSettings``, ``prealign``,
  ``robust_residual``, ``target_transform_line``.
* :mod:`.register`: robust deformable registration of a source frame onto a
  target mesh; ``RegistrationResult``, ``register``, ``surface_distance``,
  ``coarse_skip``, ``landmark_pairs``, ...
"""

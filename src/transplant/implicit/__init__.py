"""The HRBF implicit of a scan (Eq. 1), its compiled kernel, the signed-distance interface.

* :mod:`.hrbf`: hierarchical, compactly supported Hermite RBF implicit f_P
  (paper Eq. 1); ``Evaluation``, ``fit_hrbf``, ``wendland_c4``.
* :mod:`.kernel`: compiled evaluation of the hierarchical Hermite RBF sum
  (paper Eq. 1); ``Grid``, ``PointGrid``, ``build_grid``, ``evaluate_grids``.
* :mod:`.sdf`: what the solvers need of an implicit surface: adapters,
  projection, pruning tests; ``SignedDistance``, ``NormalisedSDF``,
  ``SmoothedSDF``, ``project_to_zero_set``, ``prune_masks``, ...
"""

"""ARAP, the embedded deformation graph and its Gauss-Newton solver.

* :mod:`.arap`: as-rigid-as-possible deformation energy: rotations, energy,
  right-hand side; ``fit_rotations``, ``ARAPEnergy``, ``rotations_newton``,
  ``ARAPKernel``.
* :mod:`.graph`: embedded deformation graph (Sumner, Schmid & Pauly 2007);
  ``DeformationGraph``, ``farthest_point_sampling``.
* :mod:`.graph_solver`: gauss-Newton solver of the embedded deformation graph:
  one object per graph, re-based per use; ``GraphRegistration``,
  ``CoarseResult``, ``NoCorrespondences``, ``WeightStep``,
  ``weight_schedule``, ...
"""

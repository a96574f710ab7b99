"""Meshes, point clouds, similarity transforms, the sparse SPD solver.

* :mod:`._mesh_kernels`: compiled mesh kernels, imported by
  :mod:`transplant.geometry.mesh` where they are used (numba is loaded only
  then); ``vertex_normals_kernel``, ``farthest_point_kernel``.
* :mod:`.mesh`: mesh operators: cotangent weights and Laplacian, vertex
  normals, validation, same connectivity; ``bbox_diagonal``,
  ``principal_diagonal``, ``same_connectivity``, ``edges``,
  ``vertex_components``, ...
* :mod:`.pointcloud`: point-cloud helpers: spacing, PCA normals, voxel
  averaging, voxel and Poisson-disk subsampling; ``as_points``,
  ``mean_spacing``, ``estimate_normals``, ``scan_normals``, ``outward_score``,
  ...
* :mod:`.rigid`: similarity transforms: a rotation, a uniform scale and a
  translation; ``Similarity``, ``fit_similarity``, ``apply_transform``.
* :mod:`.solve`: sparse symmetric positive-definite solves with CHOLMOD;
  ``SPDSolver``.
"""

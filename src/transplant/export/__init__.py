"""Animation files and the offline viewer.

* :mod:`._blender_alembic`: blender-side script of
  :func:`transplant.export.alembic.write_abc` (runs inside Blender, not
  imported by the package); ``imported``, ``world_vertices``.
* :mod:`.alembic`: alembic (``.abc``) export through Blender;
  ``blender_command``, ``write_abc``.
* :mod:`.animation`: animation files for other programs: OBJ rest pose, PC2,
  MDD, USD and glTF; ``Animation``, ``MorphBasis``, ``ExportResult``,
  ``load_animation``, ``write_rest_obj``, ...
* :mod:`.viewer`: an offline HTML page that plays exported glb animations side
  by side; ``Model``, ``find_three``, ``write_viewer``.
"""

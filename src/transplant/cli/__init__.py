"""Workflow glue: the command line, the config, the workflow run.

* :mod:`.commands`: command-line interface: ``transplant <command> ...``,
  every command a user or a rule runs; ``cmd_demo_data``, ``cmd_capture``,
  ``cmd_hrbf``, ``cmd_template``, ``cmd_track``, ...
* :mod:`.config`: workflow configuration: validation against the JSON schema,
  defaults, dataset resolution (frame discovery, reference frame, chunking);
  ``load_schema``, ``check``, ``validate``, ``check_target_name``,
  ``check_dataset_name``, ...
* :mod:`.configfile`: reading config files: YAML 1.2 scalars, bounded alias
  expansion, errors with line numbers; ``ConfigLoader``, ``check_expansion``,
  ``load_text``, ``load_file``, ``merge``, ...
* :mod:`.manifest`: content stamps of the user's input files: a changed file
  is seen by its content, not its time stamp; ``stamp_path``, ``sha256``,
  ``refresh``.
* :mod:`.resources`: memory and run time the workflow's jobs declare
  (``resources: mem_mb, runtime``), from the data size; ``Size``, ``runtime``,
  ``mem_mb``.
* :mod:`.run`: one call for the whole pipeline: a capture (or a mesh
  animation) and a target in, the transplanted animation out; ``RunResult``,
  ``RunError``, ``scans_pattern``, ``write_config``, ``run``, ...

Reached from here too: ``main`` (imported on first use, PEP 562: importing the
subpackage loads none of its modules).
"""

from .._util.lazy import lazy_names

#: public name -> the module of this subpackage that defines it (imported on first use, PEP 562)
_API = {
    "main": "commands",
}

__all__ = list(_API)


__getattr__, __dir__ = lazy_names(__name__, _API)

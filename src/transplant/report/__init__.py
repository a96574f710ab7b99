"""Table 1, evaluation against ground truth, figures, plots, the picture page.

* :mod:`.evaluate`: accuracy of a workflow run against ground truth (the demo
  keeps it); ``surface_distance``, ``evaluate_demo``.
* :mod:`.gallery`: the report's picture page: images with their captions, and
  links to viewer pages; ``record_caption``, ``read_caption``,
  ``write_gallery``, ``gallery_images``.
* :mod:`.plots`: per-frame plots of a run, from its metrics CSVs;
  ``read_stage_metrics``, ``plot_seconds``, ``plot_tracking``, ``plot_check``,
  ``worst_checked_frame``, ...
* :mod:`.render`: headless, deterministic pictures of meshes and scans: the
  report's strips; ``Camera``, ``Row``, ``camera_for``, ``shade``,
  ``draw_mesh``, ...
* :mod:`.table`: the workflow's report: Table 1 of the paper from the
  benchmark TSVs and metrics, and the pictures; ``read_benchmarks``,
  ``passed_check``, ``dataset_column``, ``table1``, ``to_markdown``, ...
"""

# Default configuration: the embedded demo (synthetic scans with ground truth).
# Run your own data with `snakemake -s <checkout>/Snakefile --cores 2 --configfile my.yaml`;
# a config file that has `datasets:` replaces this one's datasets. Every
# setting and its default is described in workflow/schemas/config.schema.yaml.
datasets:
  demo:
    demo:
      seed: 0
      n_frames: 40
      source_vertices: 3000
      target_factor: 3.0
      cameras: 3
      noise: 0.001
      # a second target: the same creature triangulated anew with twice the
      # first target's vertices (18K), with its own ground truth; the
      # reconstruction runs once for both
      extra_targets: {dense: 6.0}
    reference_frame: first
    # the demo's target is generated in the placement of the first frame: the
    # coarse alignment the paper asks the user for is the identity (without
    # it, the automatic similarity pre-alignment scales the source by 1.39
    # and the registration ends at 1.14% instead of 0.94%)
    target_transform: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]

# frames_per_job: auto splits a stage into about 4 jobs, with at least 10
# (hrbf, track), 500 (retarget) or 20 (transplant) frames a job: for these
# 40 frames, jobs of 10, 10, 40 and 20 frames
hrbf:
  frames_per_job: auto
track:
  frames_per_job: auto
  alpha: 1.0
retarget:
  frames_per_job: auto
transplant:
  frames_per_job: auto

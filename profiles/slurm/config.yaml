# Example profile for a SLURM cluster: `snakemake --profile profiles/slurm --configfile my.yaml`
# (needs snakemake-executor-plugin-slurm, pinned in requirements.lock).
# Set your partition and account below. Every rule declares `threads`
# (passed to SLURM as CPUs per task) and `mem_mb` / `runtime` computed from
# the data size; the small rules (all, demo_data, bind, evaluate, report,
# report_figures) run on the submitting node.
executor: slurm
jobs: 100
# aim `frames_per_job: auto` at as many jobs per stage as the cluster runs at once
# (the chunking follows from it: keep it from run to run)
# config: ["parallel_jobs=100"]
latency-wait: 60
rerun-incomplete: true
show-failed-logs: true
default-resources:
  slurm_partition: "your-partition"
  slurm_account: "your-account"
# per-rule overrides, by rule name, for example:
# set-resources:
#   track:
#     slurm_partition: "long"
#     runtime: 240
#   hrbf:
#     mem_mb: 16000

# What a laptop or workstation run needs; Snakemake uses this profile
# automatically (it looks for profiles/default/ beside the Snakefile), and
# every command-line option overrides it.
cores: all
# after a crash or kill -9: `snakemake ... --unlock`, then the same command
# redoes the interrupted jobs
rerun-incomplete: true
# a failed job's log (its whole stderr) is printed
show-failed-logs: true

# One target rule per stage: `snakemake stage_track` (or stage_hrbf, stage_template, stage_register,
# stage_retarget, stage_transplant, stage_export, stage_report) builds that stage's outputs of every
# dataset and what they need, nothing after them. The stage's own rule keeps the stage's name (`track`,
# ...), so `--forcerun track` and a profile's `set-resources: track:` still name its jobs; a target rule
# cannot take that name, because a rule name given on the command line must name a rule without
# wildcards. `--until track` does not work with the chained tracking jobs (workflow/README.md):
# `snakemake stage_track` is the way to ask for the tracking alone.


rule stage_hrbf:
    input:
        stage_outputs("hrbf"),
    localrule: True


rule stage_template:
    input:
        stage_outputs("template"),
    localrule: True


rule stage_track:
    input:
        stage_outputs("track"),
    localrule: True


rule stage_register:
    input:
        stage_outputs("register"),
    localrule: True


rule stage_retarget:
    input:
        stage_outputs("retarget"),
    localrule: True


rule stage_transplant:
    input:
        stage_outputs("transplant"),
    localrule: True


rule stage_export:
    input:
        stage_outputs("export"),
    localrule: True


rule stage_report:
    input:
        stage_outputs("report"),
    localrule: True

# transplant: range scans -> animated mesh -> animation transplanted onto a target mesh.
# Süßmuth, Zollhöfer & Greiner, "Animation Transplantation", CAVW 2010.
from snakemake.utils import min_version

min_version("8.0")


include: "workflow/rules/common.smk"
include: "workflow/rules/demo.smk"
include: "workflow/rules/capture.smk"
include: "workflow/rules/hrbf.smk"
include: "workflow/rules/template.smk"
include: "workflow/rules/track.smk"
include: "workflow/rules/register.smk"
include: "workflow/rules/retarget.smk"
include: "workflow/rules/transplant.smk"
include: "workflow/rules/export.smk"
include: "workflow/rules/report.smk"
include: "workflow/rules/targets.smk"


report: "workflow/report/workflow.rst"


# jobs too small to be worth a cluster submission
localrules:
    all,
    demo_data,
    bind,
    evaluate,
    report,
    report_figures,


rule all:
    input:
        all_outputs(),
    default_target: True

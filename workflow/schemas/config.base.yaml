# The hand-written part of the config schema: the datasets and their inputs.
# scripts/gen_schema.py merges the stages' settings (src/transplant/settings.py) into it and
# writes workflow/schemas/config.schema.yaml. A mapping {$settings: <stage>} becomes that
# stage's section (its other keys kept); a key `$settings: <stage>` among properties is
# replaced by that stage's keys.
$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  Configuration of the transplant workflow. Every key has a default; a config
  file needs only `datasets:`. Unknown keys are errors.
type: object
additionalProperties: false
properties:
  parallel_jobs:
    description: >
      Jobs of each per-frame stage (hrbf, retarget, transplant) that `frames_per_job:
      auto` aims at: about the jobs that run at once where the workflow runs (4 for a
      workstation; a cluster's node count, or its profile's `jobs`). The chunks follow
      from this value and the frame count only, so a rerun with the same value finds
      every chunk computed before. Every job still gets its stage's least frames (10
      hrbf, 1000 retarget, 20 transplant); the tracking chain's jobs run one after the
      other and keep about 4.
    type: integer
    minimum: 1
    default: 4
  datasets:
    description: >
      Map from dataset name to its inputs. A dataset gives either `scans:` (range
      scans, reconstructed in Sec. 2) or `animation:` (a mesh sequence with fixed
      connectivity that skips reconstruction), `depth:` (depth images of calibrated
      cameras, reconstructed like scans), or `demo:` (generate the synthetic
      demo data with ground truth).
    type: object
    minProperties: 1
    default: {}
    additionalProperties:
      type: object
      additionalProperties: false
      properties:
        scans:
          description: "Path pattern of the per-frame scans with a `{frame}` placeholder: point clouds (PLY, XYZ/TXT, NPY, PCD, E57, LAS/LAZ, CloudCompare ASCII) or meshes (OBJ, PLY with faces, glb/glTF, OFF, STL)."
          type: string
          pattern: "\\{frame\\}"
        animation:
          description: Path pattern of a mesh sequence (PLY, OBJ or OFF) with a `{frame}` placeholder; same connectivity in every frame.
          type: string
          pattern: "\\{frame\\}"
        depth:
          description: "Per-frame depth images of calibrated cameras, fused into one scan per frame (reconstructed in Sec. 2 like `scans:`). `images` is the path pattern of the 16-bit PNG depth images with `{camera}` and `{frame}` placeholders; `cameras` a JSON file with each camera's fx, fy, cx, cy, width, height, depth_scale and 4x4 camera-to-world pose (all cameras in one world frame)."
          type: object
          additionalProperties: false
          required: [images, cameras]
          properties:
            images: {type: string, pattern: "\\{frame\\}", description: "Path pattern of the depth images with `{camera}` (a camera name of the cameras file) and `{frame}` placeholders."}
            cameras: {type: string, description: "JSON file of the cameras: {depth_scale, cameras: {name: {fx, fy, cx, cy, width, height, pose, [depth_scale]}}}."}
        demo: {$settings: demo}
        template:
          description: Optional template mesh (PLY, OBJ, OFF). Without it, one is reconstructed from the first scan.
          type: string
        target:
          description: "The target mesh that receives the animation (PLY, OBJ, OFF); its attributes (UVs, colours) are kept. One target, named after its file stem (results/{dataset}/{stem}/); for several use `targets:`."
          type: string
        targets:
          description: "Several targets for one source animation: name -> {mesh, target_transform}. Reconstruction runs once; registration, retargeting, transfer and export run per target, into results/{dataset}/{name}/. Names are directory names, not one of the dataset's own folders (data, hrbf, track, metrics, report, export, source, register, retarget, bind, transplant, template.ply)."
          type: object
          minProperties: 1
          additionalProperties:
            type: object
            additionalProperties: false
            required: [mesh]
            properties:
              mesh:
                description: The target mesh (PLY, OBJ, OFF); its attributes (UVs, colours) are kept.
                type: string
              target_transform:
                description: Optional 4x4 row-major matrix mapping this target into the source's coordinates (a coarse rigid alignment). Without it, the alignment is found automatically.
                type: array
                minItems: 4
                maxItems: 4
                items: {type: array, minItems: 4, maxItems: 4, items: {type: number}}
              landmarks:
                description: "Optional landmark pairs [source, target], each side a vertex index of its mesh or a point [x, y, z] in its coordinates (a source point stands for its nearest source vertex): soft constraints of the coarse registration, reported with their residuals in metrics/register.json. A few pairs (up to 5) keep parts that lie against each other (arms against a torso) from sliding."
                type: array
                items:
                  type: array
                  minItems: 2
                  maxItems: 2
                  items:
                    anyOf:
                      - {type: integer, minimum: 0}
                      - {type: array, minItems: 3, maxItems: 3, items: {type: number}}
        $settings: capture
        reference_frame:
          description: Frame registered onto the target (a frame name as it appears in the pattern, or `first`).
          type: [string, integer]
          default: first
        target_transform:
          description: Optional 4x4 row-major matrix mapping the target into the source's coordinates (a coarse rigid alignment). Without it, the alignment is found automatically.
          type: array
          minItems: 4
          maxItems: 4
          items: {type: array, minItems: 4, maxItems: 4, items: {type: number}}
        landmarks:
            description: "Optional landmark pairs [source, target], each side a vertex index of its mesh or a point [x, y, z] in its coordinates (a source point stands for its nearest source vertex): soft constraints of the coarse registration, reported with their residuals in metrics/register.json. A few pairs (up to 5) keep parts that lie against each other (arms against a torso) from sliding."
            type: array
            items:
              type: array
              minItems: 2
              maxItems: 2
              items:
                anyOf:
                  - {type: integer, minimum: 0}
                  - {type: array, minItems: 3, maxItems: 3, items: {type: number}}
  hrbf: {$settings: hrbf, default: {}}
  template: {$settings: template, default: {}}
  track: {$settings: track, default: {}}
  register: {$settings: register, default: {}}
  retarget: {$settings: retarget, default: {}}
  transplant: {$settings: transplant, default: {}}
  export: {$settings: export, default: {}}

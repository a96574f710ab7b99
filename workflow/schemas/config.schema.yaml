$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  Configuration of the transplant workflow. Every key has a default; a config
  file needs only `datasets:`. Unknown keys are errors.
type: object
additionalProperties: false
properties:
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
        demo:
          description: Generate the synthetic demo data set (procedural animation, virtual range scans, target) with these settings.
          type: object
          additionalProperties: false
          properties:
            seed: {type: integer, default: 0, description: Seed of every random choice of the generator and scanner.}
            n_frames: {type: integer, minimum: 2, default: 40, description: Number of animation frames.}
            source_vertices: {type: integer, minimum: 200, default: 3000, description: Approximate vertex count of the scanned source object.}
            target_factor: {type: number, exclusiveMinimum: 0, default: 3.0, description: Target vertex count as a multiple of the source's.}
            cameras: {type: integer, minimum: 1, maximum: 3, default: 2, description: Number of virtual pinhole cameras of the range scanner.}
            noise: {type: number, minimum: 0, default: 0.001, description: Depth noise of the scanner as a fraction of the bounding-box diagonal.}
            extra_targets: {type: object, additionalProperties: {type: number, exclusiveMinimum: 0}, default: {}, description: "More targets to generate besides the first (named target): name -> vertex count as a multiple of the source's. Each is the target creature triangulated anew, with its own ground truth, transplanted from the same reconstruction."}
            capture: {"enum": ["points", "depth"], "default": "points", "description": "What the virtual scanner gives the workflow: `points` (one PLY point cloud with normals per frame) or `depth` (16-bit PNG depth images per camera and frame with a cameras JSON, fused by the capture stage as a real depth capture is)."}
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
        crop: {"type": ["array", "null"], "minItems": 2, "maxItems": 2, "items": {"type": "array", "minItems": 3, "maxItems": 3, "items": {"type": "number"}}, "default": null, "description": "Keep only the scan points inside this box, [[x0, y0, z0], [x1, y1, z1]], in the scan files' own coordinates and unit (for depth images: the world coordinates of the camera poses); null keeps every point."}
        unit: {"enum": ["mm", "cm", "m", "in", null], "default": null, "description": "Unit of the scan files' coordinates; the scans are scaled to the export's unit (export.meters_per_unit metres). null: no scaling."}
        up_axis: {"enum": ["X", "Y", "Z", "-X", "-Y", "-Z", null], "default": null, "description": "Up direction of the scan files' coordinates; the scans are turned so that it becomes the export's up_axis. null: no turn."}
        frames: {"type": ["array", "null"], "minItems": 2, "maxItems": 2, "items": {"type": ["string", "integer"]}, "default": null, "description": "First and last frame to use, [first, last], both included (frame names, or numbers of numbered frames); null uses every frame found."}
        stride: {"type": "integer", "minimum": 1, "default": 1, "description": "Use every stride-th frame from the first one used."}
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
  hrbf:
    description: Per-frame hierarchical Hermite RBF fit of the signed distance f_P (paper Eq. 1).
    type: object
    additionalProperties: false
    default: {}
    properties:
      frames_per_job: {anyOf: [{type: integer, minimum: 1}, {const: auto}], default: auto, description: "Frames fitted by one job (each job pays the Python start-up once); auto: about 4 jobs, at least 10 frames a job."}
      normals_k: {type: integer, minimum: 3, default: 12, description: Neighbours used to estimate normals of scans that have none.}
      voxel: {type: [number, "null"], minimum: 0, exclusiveMaximum: 1, default: 0.004, description: "Edge of the grid in which points and normals are averaged before the fit, as a fraction of the scan's bounding-box diagonal, when its occupied voxels hold 2 or more points on average (dense scans shrink to what this resolution needs; sparser scans and 0 or null fit every point)."}
  template:
    description: Template reconstruction from the first scan (screened Poisson, trimming, uniform remeshing).
    type: object
    additionalProperties: false
    default: {}
    properties:
      target_vertices: {type: integer, minimum: 100, default: 3000, description: Approximate vertex count after uniform remeshing (ignored when edge_length is set).}
      edge_length: {type: [number, "null"], default: null, description: "Target edge length of the uniform remeshing as a fraction of the first scan's bounding-box diagonal (overrides target_vertices)."}
      poisson_depth: {type: integer, minimum: 4, maximum: 12, default: 8, description: Octree depth of the screened Poisson reconstruction.}
      trim_spacings: {type: number, exclusiveMinimum: 0, default: 3.0, description: Faces farther than this many mean point spacings from any scan point are removed.}
      remesh_iterations: {type: integer, minimum: 1, default: 10, description: Iterations of the isotropic explicit remeshing.}
  track:
    description: Template tracking through every frame (paper Sec. 2).
    type: object
    additionalProperties: false
    default: {}
    properties:
      frames_per_job: {anyOf: [{type: integer, minimum: 1}, {const: auto}], default: auto, description: "Consecutive frames tracked by one job (the chain of jobs is kept under 200 long by growing this when needed); auto: about 4 jobs, at least 10 frames a job."}
      alpha: {type: number, exclusiveMinimum: 0, default: 1.0, description: Weight of the distance term E_dist against the ARAP term E_def (paper Eq. 3; the paper's 1.0).}
      max_iterations: {type: integer, minimum: 1, default: 8, description: "Cap on flip-flop iterations per frame (the paper: usually 3-5; 8 holds fast motion, whose frames use them all)."}
      tolerance: {type: number, exclusiveMinimum: 0, default: 1.0e-4, description: Stop when the largest vertex movement between iterations falls below this fraction of the bounding-box diagonal.}
      energy_tolerance: {type: number, exclusiveMinimum: 0, default: 1.0e-3, description: Also stop when the relative decrease of E between iterations falls below this.}
      prune_distance: {type: number, exclusiveMinimum: 0, default: 3.0, description: Prune a vertex's data term when its pseudo-correspondence lies farther than this many mean scan spacings from the scan.}
      prune_angle: {type: number, exclusiveMinimum: 0, maximum: 180, default: 45.0, description: Prune a vertex's data term when its normal and the distance gradient differ by more than this angle (degrees).}
      solver: {type: string, enum: [pcg, cholesky], default: pcg, description: "Linear solver of Eq. 5: conjugate gradients preconditioned by the once-factorised Laplacian system (pcg), or a CHOLMOD refactorisation of the full 3n system per iteration (cholesky, the exact reference)."}
      cg_tolerance: {type: number, exclusiveMinimum: 0, default: 1.0e-5, description: Tightest relative residual of the inner conjugate-gradient solves.}
      cg_max_iterations: {type: integer, minimum: 1, default: 30, description: Cap on conjugate-gradient iterations per solve.}
      cg_forcing: {type: number, exclusiveMinimum: 0, default: 0.1, description: Loosest relative residual of the inner solves early in a frame (inexact Newton forcing term).}
      cg_forcing_min: {type: number, minimum: 0, default: 0.05, description: "Tightest relative residual the forcing term asks of the inner solves late in a frame, unless cg_tolerance is reached first (0: it follows the energy decrease down)."}
      rigid_iterations: {type: integer, minimum: 0, default: 0, description: Point-to-plane rigid pre-alignment steps per frame (0 = off).}
      rigid_samples: {type: integer, minimum: 1, default: 4000, description: Vertices sampled by the rigid pre-alignment.}
      coarse: {type: string, enum: [auto, graph, none], default: auto, description: "Coarse stage per frame for large inter-frame motion: a deformation-graph registration (Sec. 3) before the flip-flop, on the frames that need it (auto: the frames whose start, the prediction or the previous result, has more than coarse_fraction of its vertices off the scan), on every frame (graph), or never (none, the paper's Sec. 2)."}
      coarse_threshold: {type: number, exclusiveMinimum: 0, default: 1.0, description: "Distance in scan spacings beyond which a starting vertex counts as off the frame. A frame whose median |f| at the starting vertices exceeds it is far: the coarse stage registers it with the full w_dist schedule instead of the quick run."}
      coarse_fraction: {type: number, minimum: 0, exclusiveMaximum: 1, default: 0.05, description: "Fraction of the starting vertices outside the scan's holes that may be off the frame (farther than coarse_threshold spacings) for the start to fit it: a previous result that fits is the start without a prediction, and with coarse: auto a frame whose start fits skips the coarse stage."}
      coarse_nodes: {type: [integer, "null"], minimum: 4, default: null, description: Deformation-graph nodes of the coarse stage (null is 100).}
      coarse_samples: {type: [integer, "null"], minimum: 1, default: 2000, description: Vertices sampled for the coarse stage's data term.}
      coarse_retry: {type: number, minimum: 0, maximum: 1, default: 0.04, description: "When the quick coarse run leaves this fraction more of its data vertices in the hole test than the previous frame's result had, the frame is registered again with the full schedule (1 never retries)."}
      coverage: {type: number, minimum: 0, default: 1.0, description: "Weight of a scan-to-mesh point-to-plane term (each scan point against the tangent plane of its nearest vertex) relative to the paper's distance term; 0 is the paper's one-sided energy, 1 the default. A deviation from the paper: the one-sided distance cannot see a mesh that leaves part of the scan uncovered, so where a body is stretched the template slides along its own axis instead (cactus poses 1-3 at 4% error; with 1.0 at 1.3%, the sequence mean 0.81% -> 0.42%). About a third more time per frame; needs the HRBF's scan points."}
      coverage_angle: {type: number, exclusiveMinimum: 0, maximum: 180, default: 90.0, description: The coverage term drops a pair whose vertex normal and scan gradient differ by more than this angle (degrees; 90 keeps all but opposite-facing pairs).}
      coverage_samples: {type: [integer, "null"], minimum: 1, default: null, description: Scan points used by the coverage term per frame (an evenly spread subset; null uses the template's vertex count).}
      recover: {anyOf: [{const: 0}, {type: number, minimum: 1}], default: 2.0, description: "When a frame's final energy exceeds this many times the previous frame's, the frame is registered again with the full schedule from the previous pose and from the template, and the result with the lowest truncated energy is kept (0 never does)."}
      predict: {type: boolean, default: true, description: "Start a frame that the previous result does not fit (coarse_fraction) from a constant-velocity prediction (the last motion as rigid motions of the coarse stage's graph nodes, applied once more) instead of the previous frame (the paper). A deviation from the paper for fast motion."}
      check_residual: {anyOf: [{const: 0}, {type: number, minimum: 1}], default: 2.5, description: "A frame fails its check when its residual (RMS distance of the vertices with scan support to the scan, in scan spacings) exceeds this many times the median of the last good frames' (0: no residual test)."}
      check_holes: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.05, description: "A frame fails its check when its share of template vertices without scan support (the hole test) exceeds the last good frames' median by more than this (1: no holes test)."}
      check_uncovered: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.02, description: "A frame fails its check when its share of scan points farther than prune_distance spacings from the tracked surface exceeds the last good frames' median by more than this (1: no coverage test)."}
      check_window: {type: integer, minimum: 1, default: 10, description: "Number of last good frames whose medians are the check's baseline."}
      repair: {type: boolean, default: true, description: "Register a frame that fails its check again (from the previous pose and from the template, the full coarse schedule, as the recovery does) before the chain moves on; a frame that still fails is listed in Table 1."}
  register:
    description: Robust deformable registration of the reference frame onto the target (paper Sec. 3).
    type: object
    additionalProperties: false
    default: {}
    properties:
      n_nodes: {type: [integer, "null"], minimum: 4, default: null, description: "Number of deformation-graph nodes; null chooses clip(n/30, 100, 600) for n source vertices."}
      node_spacing: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "Node spacing as a fraction of the bounding-box diagonal of the target mapped into the source's frame by the pre-alignment (overrides n_nodes)."}
      k: {type: integer, minimum: 1, default: 4, description: Each vertex blends its k nearest nodes (weights from the (k+1)-th).}
      w_rot: {type: number, minimum: 0, default: 10.0, description: "Weight of the rigidity term Rot. The paper uses 1 in its own (unstated) units; coordinates here are scaled by the target's bounding-box diagonal, where 1 lets the graph slide along the surface (2% correspondence error on the demo) and 10 does not."}
      w_con: {type: number, minimum: 0, default: 30.0, description: "Weight of the consistency term Con (the paper's 10, in its own unit). In the diagonal-normalised unit 30 keeps the coarse stage to the large-scale deformation: mean correspondence error 0.96% against 1.05% on the 3K -> 9K demo pair, 0.90% against 1.01% on 11K -> 53K."}
      w_dist_start: {type: number, exclusiveMinimum: 0, default: 0.0078125, description: Initial weight of the distance term (1/128; multiplied by w_dist_factor every Gauss-Newton step).}
      w_dist_factor: {type: number, minimum: 1, default: 4.0, description: "Growth of the distance weight per Gauss-Newton step (the paper, after Li et al. 2008, doubles it; 4 reaches the top weight in 7 steps instead of 13: on a 6890 -> 10000-vertex demo pair the coarse stage took 3.0 s instead of 5.5 s at 1.18% instead of 1.22% mean correspondence error)."}
      w_dist_max: {type: number, exclusiveMinimum: 0, default: 32.0, description: Upper bound of the distance weight (the paper's 32).}
      max_steps: {type: integer, minimum: 1, default: 20, description: Cap on Gauss-Newton steps of the coarse stage.}
      tolerance: {type: number, exclusiveMinimum: 0, default: 1.0e-3, description: Stop the coarse stage at the top weight once the relative energy decrease falls below this.}
      prune_distance: {type: number, exclusiveMinimum: 0, default: 3.0, description: Prune correspondences whose pseudo-correspondence is farther than this many target spacings from the target points.}
      prune_angle: {type: number, exclusiveMinimum: 0, maximum: 180, default: 45.0, description: Prune correspondences whose normals differ by more than this angle (degrees).}
      final_warp: {type: boolean, default: true, description: Refine the coarse registration with the Sec. 2 tracker against the target.}
      warp_alpha: {type: number, exclusiveMinimum: 0, default: 1.0, description: alpha of the final warp (paper Eq. 3).}
      warp_iterations: {type: integer, minimum: 1, default: 5, description: Cap on flip-flop iterations of the final warp (the paper reports 3-5).}
      warp_tolerance: {type: number, exclusiveMinimum: 0, default: 1.0e-4, description: Convergence tolerance of the final warp (largest move over the diagonal).}
      data_samples: {type: [integer, "null"], minimum: 1, default: null, description: "Vertices sampled for the coarse stage's data term; null uses 10 per node."}
      damping: {type: number, minimum: 0, default: 1.0e-4, description: Initial Levenberg damping of the Gauss-Newton steps.}
      coarse_prune_spacing: {type: string, enum: [target, coarser], default: target, description: "Unit of the coarse stage's hole test: the target's mean point spacing (the paper's rule), or the larger of the target's and the source's."}
      coarse_levels_skip: {anyOf: [{type: integer, minimum: 0}, {const: auto}], default: auto, description: "The coarse stage fits the target's HRBF without its finest levels (a smoothed target), so the source's small-scale detail does not lock onto the target's different detail; the final warp uses the full HRBF. auto leaves out as many levels as keep the truncated zero set within the hole test at the target's own points (a fixed count failed on coarse targets: 41% error on the 600 -> 1200 demo pair with one level left out, 1.4% with auto)."}
      w_reverse: {type: number, minimum: 0, default: 1.0, description: "Weight of the target-to-source term (evenly spread target samples pulled onto their nearest deformed source vertex, point-to-plane; not in the paper). It makes a smaller source cover the whole target: 0.96% against 1.26% mean correspondence error on the 3K -> 9K demo pair. 0: the paper's energy."}
      reverse_samples: {type: [integer, "null"], minimum: 1, default: null, description: "Target samples of the target-to-source term and of coarse_levels_skip: auto; null uses data_samples."}
      projection_steps: {type: integer, minimum: 1, default: 3, description: "Newton steps onto the zero set for the pseudo-correspondences of the coarse stage's hole test (1: the paper's first-order estimate, which misses the surface when the source is far and prunes valid correspondences on dense targets: 5.9% against 0.98% error on the 11K -> 53K demo pair)."}
      w_landmark: {type: number, minimum: 0, default: 1000.0, description: "Weight of a target's landmarks (its landmarks: pairs, soft point-to-point constraints of the coarse stage, not in the paper) at every coarse step, in the diagonal-normalised unit; the distance term's weight per vertex grows from w_dist_start to w_dist_max, so the landmarks steer the early steps and the data decides at the end."}
      two_way: {type: [number, "null"], minimum: 1, default: 1.5, description: "Two-way correspondence test of the coarse stage (not in the paper): a source vertex is not pulled to its closest target point when another part of the deformed source lies more than this many times nearer to that point (plus one target spacing), e.g. a hand beside the hip pulled onto the hip. null: off. On faust-dev body 0 onto body 20 (arms down onto arms raised): 3.16% mean / 22% p95 correspondence error without the test."}
  retarget:
    description: Deformation transfer of the animation onto the registered reference (paper Sec. 4.1).
    type: object
    additionalProperties: false
    default: {}
    properties:
      frames_per_job: {anyOf: [{type: integer, minimum: 1}, {const: auto}], default: auto, description: "Frames retargeted by one job; auto: about 4 jobs, at least 1000 frames a job (a frame costs little, and its result does not depend on the chunking)."}
  transplant:
    description: Transfer of the retargeted animation onto the target mesh (paper Sec. 4.2).
    type: object
    additionalProperties: false
    default: {}
    properties:
      frames_per_job: {anyOf: [{type: integer, minimum: 1}, {const: auto}], default: auto, description: "Frames transferred by one job (each job warm-starts frame by frame); auto: about 4 jobs, at least 20 frames a job."}
      max_iterations: {type: integer, minimum: 1, default: 6, description: Cap on ARAP (flip-flop) iterations per frame.}
      tolerance: {type: number, exclusiveMinimum: 0, default: 1.0e-4, description: "Stop when the RMS vertex step between iterations falls below this fraction of the target's size (its bounding-box diagonal in its principal frame, which does not change when the target is turned)."}
      rotation_steps: {type: integer, minimum: 1, default: 2, description: Newton steps of the per-vertex rotation fit in each local step (warm-started from the previous rotations).}
  export:
    description: Animation files for other programs (OBJ + PC2/MDD point caches, USD, glTF), written for the reconstructed source and for every target.
    type: object
    additionalProperties: false
    default: {}
    properties:
      fps: {"type": "number", "exclusiveMinimum": 0, "default": 25.0, "description": "Frames per second of the exported animations."}
      up_axis: {"type": "string", "enum": ["Y", "Z"], "default": "Y", "description": "The data's up axis; USD records it, glTF (always +Y up) is turned to it."}
      meters_per_unit: {"type": "number", "exclusiveMinimum": 0, "default": 1.0, "description": "Size of one unit of the data in metres; USD records it, glTF positions are scaled by it."}
      formats: {"type": "array", "minItems": 1, "uniqueItems": true, "items": {"enum": ["obj", "pc2", "mdd", "usd", "glb", "glb-pca"]}, "default": ["obj", "pc2", "mdd", "usd", "glb"], "description": "Files to write: obj (rest.obj), pc2 (animation.pc2), mdd (animation.mdd), usd (animation.usdc), glb (animation.glb, one morph target per frame), glb-pca (animation-pca.glb, a truncated basis of morph targets)."}
      start_frame: {"type": "number", "default": 0.0, "description": "Frame number of the first frame in PC2 and USD (0: frame k plays at Blender's scene frame k)."}
      pca_components: {"type": "integer", "minimum": 1, "default": 16, "description": "Morph targets of glb-pca (the most it uses when pca_rms_tolerance is set)."}
      pca_rms_tolerance: {"type": ["number", "null"], "exclusiveMinimum": 0, "default": null, "description": "If set, glb-pca uses the fewest morph targets whose RMS vertex error is at most this fraction of the rest mesh's bounding-box diagonal."}

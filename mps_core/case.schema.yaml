$schema: "http://json-schema.org/draft-07/schema#"
title: mps-stage case config
description: >
  A standalone MPS case (dam break, hydrostatic tank, box of fluid blocks) run by
  `mps-stage case CONFIG --out DIR`. SI units (m, s, kg); gravity acts along the last axis
  (y in 2D, z in 3D); the tank's interior starts at the origin (left/front faces at 0, floor
  at height 0). Every key is documented in docs/mps_cli.md. Defaults are applied by
  mps_core.case after validation; the `mps` defaults equal those of mps_core.params.Params.
type: object
additionalProperties: false
required: [case, run]

# YAML anchors merged into the schemas below with `<<` (not a schema: JSON Schema ignores
# unknown top-level keywords)
x-anchors:
  # keys every case type has
  common: &common
    type: {type: string, description: "case type: dam_break, hydrostatic_tank or box"}
    dim: {type: integer, enum: [2, 3], default: 2, description: "2 or 3 dimensions"}
    l0: {type: number, exclusiveMinimum: 0,
         description: "initial particle spacing (m); tank faces must lie on multiples of l0"}
    wall_layers: {type: integer, minimum: 1, default: 1,
                  description: "wall particle layers (pressure computed) before the dummies"}
  nullable_length: &nullable_length
    type: [number, "null"]
    exclusiveMinimum: 0
    default: null
  vector: &vector
    type: array
    items: {type: number}
    minItems: 2
    maxItems: 3

  kind_name: &kind_name
    type: string
    enum: [fluid, wall, dummy, rigid, buffer]

definitions:
  dam_break:
    type: object
    additionalProperties: false
    required: [type, l0, a]
    properties:
      <<: *common
      a: {type: number, exclusiveMinimum: 0,
          description: "column width (m); the column is height_ratio x a high"}
      height_ratio: {type: number, exclusiveMinimum: 0, default: 2.0,
                     description: "column height / width (Martin & Moyce n^2 = 2)"}
      tank_length:
        <<: *nullable_length
        description: "tank interior length (m); null: 5 a"
      tank_height:
        <<: *nullable_length
        description: "tank interior height (m); null: column height + 2 l0"
      breadth:
        <<: *nullable_length
        description: "3D: tank breadth across the flow (m); null: a/2 rounded to a multiple of l0"
      open_top: {type: boolean, default: true, description: "no lid on the tank"}

  hydrostatic_tank:
    type: object
    additionalProperties: false
    required: [type, l0, width, depth]
    properties:
      <<: *common
      width: {type: number, exclusiveMinimum: 0, description: "tank interior width (m)"}
      depth: {type: number, exclusiveMinimum: 0, description: "water depth at rest (m)"}
      breadth:
        <<: *nullable_length
        description: "3D: tank interior breadth (m); null: width"
      freeboard:
        type: [number, "null"]
        minimum: 0
        default: null
        description: "wall height above the water (m); null: 2 l0"

  box:
    type: object
    additionalProperties: false
    required: [type, l0, size, fluid]
    properties:
      <<: *common
      size:
        <<: *vector
        description: "tank interior size (m), one entry per axis, from the origin"
      open_top: {type: boolean, default: true, description: "no lid on the tank"}
      fluid:
        type: array
        minItems: 1
        description: "fluid blocks, each filled on the lattice; blocks may not overlap"
        items:
          type: object
          additionalProperties: false
          required: [lo, hi]
          properties:
            lo:
              <<: *vector
              description: "lower corner (m)"
            hi:
              <<: *vector
              description: "upper corner (m)"

properties:
  name:
    type: string
    pattern: "^[A-Za-z0-9_.-]+$"
    description: "case name (run.json scenario, output attributes); default: the file's stem"

  case:
    type: object
    description: "geometry; the keys depend on `type`"
    required: [type]
    properties:
      type: {type: string, enum: [dam_break, hydrostatic_tank, box],
             description: "case type (mps_core.case.CASE_TYPES)"}
    allOf:
      - if: {required: [type], properties: {type: {const: dam_break}}}
        then: {$ref: "#/definitions/dam_break"}
      - if: {required: [type], properties: {type: {const: hydrostatic_tank}}}
        then: {$ref: "#/definitions/hydrostatic_tank"}
      - if: {required: [type], properties: {type: {const: box}}}
        then: {$ref: "#/definitions/box"}

  mps:
    type: object
    additionalProperties: false
    default: {}
    description: "numerical and physical parameters: mps_core.params.Params fields"
    properties:
      scheme: {type: string, default: emps,
               description: "time integration, a name in mps_core.schemes.SCHEMES: emps
                 (explicit, weakly compressible) or simps (semi-implicit)"}
      gradient: {type: string, default: mps,
                 description: "pressure-gradient operator (mps_core.schemes.OPERATORS): mps,
                   mps_corrected (MPS with the corrective matrix where n >= beta n0) or lsmps"}
      laplacian: {type: string, default: mps,
                  description: "Laplacian operator (viscosity, PPE): mps or lsmps"}
      lsmps_gradient_order: {type: integer, minimum: 1, maximum: 4, default: 1,
                             description: "LS-MPS polynomial order of the gradient"}
      lsmps_laplacian_order: {type: integer, minimum: 1, maximum: 4, default: 2,
                              description: "LS-MPS polynomial order of the Laplacian"}
      re_factor: {type: number, default: 2.1,
                  description: "re / l0 of number density, gradient and divergence"}
      re_lap_factor: {type: [number, "null"], default: null,
                      description: "re / l0 of the Laplacian; null: 3.1 (simps) or re_factor (emps)"}
      rho: {type: number, default: 1000.0, description: "density (kg m^-3)"}
      nu: {type: number, default: 1.0e-6, description: "kinematic viscosity (m^2 s^-1)"}
      g:
        type: [array, "null"]
        items: {type: number}
        default: null
        description: "gravity vector (m s^-2), dim entries; null: -9.81 on the last axis"
      c:
        type: [number, string]
        default: auto
        description: "E-MPS sound speed (m/s; SI-MPS reference speed c/10); auto:
          sound_speed_factor x sqrt(2 |g| H), H the deepest fluid"
      sound_speed_factor: {type: number, exclusiveMinimum: 0, default: 10.0,
                           description: "factor of c = auto"}
      u_ref: {type: [number, "null"], default: null,
              description: "speed that caps dt at rest (m/s); null: c/10"}
      gravity_ramp: {type: number, default: 0.0,
                     description: "s over which gravity rises smoothly from 0 (0: at once)"}
      dt: {type: [number, "null"], default: null,
           description: "fixed time step (s); null: adaptive from the limits below"}
      dt_max: {type: [number, "null"], default: null,
               description: "upper bound of the adaptive step (s)"}
      courant: {type: number, default: 0.1, description: "dt <= courant l0 / max|u|"}
      cfl_sound: {type: number, default: 0.2, description: "dt <= cfl_sound l0 / c (emps)"}
      diffusion_number: {type: [number, "null"], default: null,
                         description: "dt <= diffusion_number l0^2 / nu; null: 1/(2 dim)"}
      max_courant: {type: number, default: 0.5,
                    description: "a step with max|u| dt / l0 above this stops the run"}
      dummy_pressure: {type: string, default: wall,
                       description: "wall: dummies carry their wall's pressure in the
                         gradient; none: dummies count in n only"}
      smoothing: {type: number, default: 0.0,
                  description: "E-MPS pressure smoothing weight in [0, 1]"}
      fuse_viscosity: {type: boolean, default: false,
                       description: "evaluate the viscous term in the pressure-gradient
                         pass of the step before, at (r*, u*): one pair pass fewer (MPS
                         operators, re_lap = re)"}
      alpha: {type: number, default: 0.05,
              description: "SI-MPS Tanaka-Masunaga weight of the density-deviation source"}
      beta: {type: number, default: 0.97,
             description: "SI-MPS free surface: n* < beta n0"}
      compressibility: {type: number, default: 4.5e-10,
                        description: "SI-MPS compressibility (1/Pa) of the PPE diagonal term"}
      clip_negative: {type: boolean, default: true,
                      description: "SI-MPS: clip negative pressures before the gradient"}
      solver: {type: string, default: auto, description: "SI-MPS PPE solver: auto, cg, bicgstab"}
      solver_rtol: {type: number, exclusiveMinimum: 0, default: 1.0e-9,
                    description: "relative residual of the PPE solve"}
      solver_maxiter: {type: integer, minimum: 1, default: 5000,
                       description: "iteration cap of the PPE solve"}
      collision: {type: boolean, default: true, description: "particle collision model"}
      collision_distance: {type: number, default: 0.5,
                           description: "collide below collision_distance x l0"}
      restitution: {type: number, default: 0.2, description: "coefficient of restitution"}
      neighbour_mode: {type: string, default: direct,
                       description: "direct (reorder by bucket) or indirect (linked list)"}
      skin: {type: number, default: 0.1, description: "list radius = max re x (1 + skin)"}
      rebuild: {type: string, default: step,
                description: "neighbour list: step (every step) or auto (on displacement)"}
      rebuild_check: {type: string, enum: [absolute, relative], default: absolute,
                      description: "auto's test: absolute (2 max displacement > skin re) or
                      relative (largest relative displacement of pairs within re)"}
      threads: {type: integer, minimum: 0, default: 0, description: "numba threads (0: all)"}

  parallel:
    type: object
    additionalProperties: false
    default: {}
    description: "distributed runs (mpiexec -n N mps-stage case ...); ignored on one rank"
    properties:
      partition: {type: string, enum: [rcb, sfc, metis], default: rcb,
                  description: "bucket partition over the ranks: rcb (recursive coordinate
                    bisection), sfc (Hilbert curve) or metis (needs pymetis)"}
      balance_threshold: {type: number, minimum: 0, default: 0.05,
                          description: "repartition at a list rebuild when the most loaded
                            rank exceeds the mean load by this fraction"}
      halo_layers: {type: integer, minimum: 1, maximum: 4, default: 2,
                    description: "depth of each rank's halo in buckets: with 2, the ghosts
                      serve until a particle has moved half the list radius, and the list
                      rebuilds between decompositions only sort the rank's rows (1: every
                      rebuild migrates, balances and exchanges ghosts)"}
      load:
        type: string
        enum: [pairs, kinds]
        default: pairs
        description: "load model the partition balances: pairs (each particle's pair work in
          the last neighbour list, by kind) or kinds (parallel.cost per particle kind; all 1:
          particle counts)"
      cost:
        type: object
        additionalProperties: false
        default: {}
        description: "load of one particle by kind (integers; the partition balances the sum);
          read with load: kinds"
        properties:
          fluid: {type: integer, minimum: 0, default: 1, description: "load of a fluid particle"}
          wall: {type: integer, minimum: 0, default: 1, description: "load of a wall particle"}
          dummy: {type: integer, minimum: 0, default: 1, description: "load of a dummy particle"}
          rigid: {type: integer, minimum: 0, default: 1, description: "load of a rigid-body particle"}
          buffer: {type: integer, minimum: 0, default: 1, description: "load of an inflow buffer particle"}

  run:
    type: object
    additionalProperties: false
    required: [end_time]
    properties:
      end_time: {type: number, exclusiveMinimum: 0, description: "simulated end time (s)"}
      output_interval:
        type: [number, "null"]
        exclusiveMinimum: 0
        default: null
        description: "snapshot interval (s); null: first and last state only"
      checkpoint_interval:
        type: [number, "null"]
        exclusiveMinimum: 0
        default: null
        description: "checkpoint interval (s), plus one at the end; null: no checkpoints"
      probe_interval:
        type: [number, "null"]
        exclusiveMinimum: 0
        default: null
        description: "probe sampling interval (s); null: output_interval"
      keep_checkpoints: {type: integer, minimum: 0, default: 0,
                         description: "keep the newest N checkpoints (0: all)"}
      progress: {type: boolean, default: true,
                 description: "progress bar on stderr (--no-progress turns it off)"}

  output:
    type: object
    additionalProperties: false
    default: {}
    properties:
      fields:
        type: array
        items: {type: string}
        uniqueItems: true
        default: [velocity, pressure, number_density, kind, gid]
        description: "snapshot arrays besides the positions (mps_core.io.SnapshotWriter)"
      kinds:
        type: array
        items: *kind_name
        minItems: 1
        uniqueItems: true
        default: [fluid, wall]
        description: "particle kinds written to the snapshots"
      float32: {type: boolean, default: true,
                description: "snapshot floats as float32 (false: float64, exact)"}
      compression: {type: string, enum: [none, gzip, lzf], default: none,
                    description: "snapshot compression"}
      checkpoint_compression: {type: string, enum: [none, gzip, lzf], default: none,
                               description: "checkpoint compression (lossless)"}

  probes:
    type: object
    additionalProperties: false
    default: {}
    properties:
      pressure:
        type: array
        default: []
        description: "pressure sensors"
        items:
          type: object
          additionalProperties: false
          required: [name, position]
          properties:
            name: {type: string, description: "unique probe name"}
            position:
              <<: *vector
              description: "sensor position (m), dim coordinates, vertical last"
            radius: {type: [number, "null"], exclusiveMinimum: 0, default: null,
                     description: "sensor radius (m); null: re"}
            kinds:
              type: array
              items: *kind_name
              minItems: 1
              default: [fluid, wall, rigid]
              description: "particle kinds read"
            order: {type: integer, enum: [0, 1], default: 1,
                    description: "1: weighted least-squares linear fit; 0: weighted mean"}
      water_level:
        type: array
        default: []
        description: "water-level gauges"
        items:
          type: object
          additionalProperties: false
          required: [name, position]
          properties:
            name: {type: string, description: "unique probe name"}
            position:
              type: [number, array]
              items: {type: number}
              minItems: 1
              maxItems: 2
              description: "horizontal position (m): x in 2D, [x, y] in 3D"
            radius: {type: [number, "null"], exclusiveMinimum: 0, default: null,
                     description: "column radius (m); null: l0"}
            max_gap: {type: [number, "null"], exclusiveMinimum: 0, default: null,
                      description: "gap (m) that ends the water column; null: re"}

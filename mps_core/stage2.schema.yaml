# JSON schema (draft 7, in YAML) of the `stage2` section of a scenario config: the MPS
# run-up over the coast fed by the stage-1 handoff (`mps-stage runup`, docs/runup.md).
$schema: "http://json-schema.org/draft-07/schema#"
type: object
additionalProperties: false
required: [l0, length]
properties:
  dim: {enum: [2, 3], default: 2}
  l0: {type: number, exclusiveMinimum: 0}
  length: {type: number, exclusiveMinimum: 0}
  level: {type: [number, "null"], default: null}
  scheme: {enum: [emps, simps], default: emps}
  re_factor: {type: number, minimum: 1.5, maximum: 4.5, default: 2.1}
  sound_speed: {type: [number, "null"], exclusiveMinimum: 0, default: null}
  viscosity: {type: number, minimum: 0, default: 1.0e-6}
  collision: {type: boolean, default: true}
  threads: {type: integer, minimum: 0, default: 0}
  start_time: {type: [number, "null"], default: null}
  end_time: {type: [number, "null"], default: null}
  start_lead: {type: number, minimum: 0, default: 0.05}
  edge:
    type: object
    additionalProperties: false
    default: {}
    properties:
      inland: {enum: [left, right, auto], default: auto}
      s_slice: {type: [number, "null"], default: null}
      s_range:
        type: [array, "null"]
        items: {type: number}
        minItems: 2
        maxItems: 2
        default: null
      side_walls: {type: boolean, default: true}
      tolerance: {type: number, minimum: 0, default: 1.0}
  terrain:
    type: [object, "null"]
    default: null
    required: [kind]
    properties:
      kind: {type: string}
  outflow:
    type: object
    additionalProperties: false
    default: {}
    properties:
      kind: {enum: [wall, level], default: wall}
      level: {type: [number, "null"], default: null}
      speed: {type: number, default: 0.0}
  products:
    type: object
    additionalProperties: false
    default: {}
    properties:
      cell: {type: [number, "null"], exclusiveMinimum: 0, default: null}
      arrival_threshold: {type: [number, "null"], exclusiveMinimum: 0, default: null}
      every: {type: integer, minimum: 1, default: 5}
  gauges:
    type: array
    default: []
    items:
      type: object
      additionalProperties: false
      required: [name, x, y]
      properties:
        name: {type: string, pattern: "^[A-Za-z0-9_.-]+$"}
        x: {type: number}
        y: {type: number}
  stage1_gauges: {type: boolean, default: true}
  gauge_interval: {type: [number, "null"], exclusiveMinimum: 0, default: null}
  handoff:
    type: [object, "null"]
    default: null
    additionalProperties: false
    required: [polyline]
    properties:
      polyline:
        type: array
        minItems: 2
        items: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
      spacing: {type: [number, "null"], exclusiveMinimum: 0, default: null}
      interval: {type: number, exclusiveMinimum: 0, default: 1.0}
      file: {type: string, pattern: "^[A-Za-z0-9_.-]+$", default: handoff_stage3.nc}
  output:
    type: object
    additionalProperties: false
    default: {}
    properties:
      snapshot_interval: {type: [number, "null"], exclusiveMinimum: 0, default: null}
      checkpoint_interval: {type: [number, "null"], exclusiveMinimum: 0, default: null}
      keep_checkpoints: {type: integer, minimum: 0, default: 0}
      progress: {type: boolean, default: true}

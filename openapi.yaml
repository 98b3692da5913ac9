openapi: 3.1.0
info:
  title: pedcast
  version: 0.1.0
  summary: Pedestrian trajectory forecasts from ONNX models.
  description: |
    Send a scene (timestamped frames of pedestrians and vehicles); get back S sampled 12-step futures
    (0.4 s apart, 4.8 s in all) for every pedestrian that can be predicted, in your own coordinate frame.
    Frames may come at any rate: they are resampled onto the model's 8 observation steps t0 - 0.4 k s
    (k = 7..0), t0 being the last frame's time, and must cover t0 - 2.8 s.
    Every failure answers an `Error` object with a stable `code`.
servers:
  - url: http://localhost:8080
# No key unless the server runs with --api-keys-file (then the routes that list 401 need one).
security:
  - {}
  - apiKey: []
paths:
  /v1/predict:
    post:
      operationId: predict
      summary: Forecast one scene.
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: '#/components/schemas/PredictRequest' }
            example:
              num_samples: 2
              seed: 7
              frames:
                - { t: 0.0, agents: [ { id: a, type: pedestrian, x: 0.0, y: 0.0 }, { id: 9, type: vehicle, x: -20.0, y: 3.0 } ] }
                - { t: 1.4, agents: [ { id: a, type: pedestrian, x: 1.8, y: 0.1 }, { id: 9, type: vehicle, x: -6.0, y: 3.0 } ] }
                - { t: 2.8, agents: [ { id: a, type: pedestrian, x: 3.6, y: 0.2 }, { id: 9, type: vehicle, x: 8.0, y: 3.0 } ] }
      responses:
        '401': { $ref: '#/components/responses/Unauthorized' }
        '200':
          description: The forecast.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Forecast' }
        '400': { $ref: '#/components/responses/BadRequest' }
        '404': { $ref: '#/components/responses/NotFound' }
        '408': { $ref: '#/components/responses/Timeout' }
        '413': { $ref: '#/components/responses/TooLarge' }
        '422': { $ref: '#/components/responses/Unprocessable' }
        '500': { $ref: '#/components/responses/Internal' }
        '503': { $ref: '#/components/responses/Unavailable' }
  /v1/predict/batch:
    post:
      operationId: predictBatch
      summary: Forecast several scenes; one bad scene fails only itself.
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: '#/components/schemas/BatchRequest' }
      responses:
        '401': { $ref: '#/components/responses/Unauthorized' }
        '200':
          description: 'One result per scene, in order: a forecast or an error.'
          content:
            application/json:
              schema: { $ref: '#/components/schemas/BatchResponse' }
        '400': { $ref: '#/components/responses/BadRequest' }
        '408': { $ref: '#/components/responses/Timeout' }
        '413': { $ref: '#/components/responses/TooLarge' }
        '422': { $ref: '#/components/responses/Unprocessable' }
        '500': { $ref: '#/components/responses/Internal' }
        '503': { $ref: '#/components/responses/Unavailable' }
  /v1/models:
    get:
      operationId: listModels
      summary: The loaded models and the default one.
      responses:
        '401': { $ref: '#/components/responses/Unauthorized' }
        '200':
          description: Models.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/ModelList' }
  /v1/models/{name}:
    get:
      operationId: getModel
      summary: One model.
      parameters:
        - { name: name, in: path, required: true, schema: { type: string }, example: si-pvi-conv }
      responses:
        '401': { $ref: '#/components/responses/Unauthorized' }
        '200':
          description: The model.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/ModelInfo' }
        '404': { $ref: '#/components/responses/NotFound' }
  /healthz:
    get:
      operationId: healthz
      summary: Liveness; 200 while the process serves.
      responses:
        '200':
          description: Alive.
          content:
            application/json:
              schema:
                type: object
                required: [status]
                properties: { status: { const: ok } }
  /readyz:
    get:
      operationId: readyz
      summary: Readiness; 200 when models are loaded and the server is not draining, else 503 shutting_down.
      responses:
        '200':
          description: Ready.
          content:
            application/json:
              schema:
                type: object
                required: [status, models]
                properties:
                  status: { const: ready }
                  models: { type: integer, minimum: 1 }
        '503': { $ref: '#/components/responses/Unavailable' }
  /metrics:
    get:
      operationId: metrics
      summary: Prometheus metrics (text exposition format).
      responses:
        '401': { $ref: '#/components/responses/Unauthorized' }
        '200':
          description: Metrics.
          content:
            text/plain:
              schema: { type: string }
  /openapi.yaml:
    get:
      operationId: openapi
      summary: This document.
      responses:
        '200':
          description: OpenAPI 3.1 YAML.
          content:
            application/yaml:
              schema: { type: string }
  /:
    get:
      operationId: viewer
      summary: 'The scene viewer: a self-contained page (no external resources) that loads, predicts and draws scenes through this API.'
      responses:
        '200':
          description: The viewer page.
          content:
            text/html:
              schema: { type: string }
  /v1/synth:
    get:
      operationId: synth
      summary: 'A synthetic scene, the one `pedcast synth` writes for the same options; a valid body for POST /v1/predict.'
      description: |
        Pedestrians walking at about 1.3 m/s with a wandering heading and tracker noise, vehicles driving straight
        on axis-aligned lanes. The same options give the same bytes. Under the server's scene limits
        (`too_many_pedestrians`, `too_many_vehicles`, `too_many_agents`, `too_many_frames`, the body size limit)
        and admitted like the prediction routes (503 `overloaded` beyond `--max-in-flight`).
      parameters:
        - { name: pedestrians, in: query, schema: { type: integer, minimum: 0, default: 12 } }
        - { name: vehicles, in: query, schema: { type: integer, minimum: 0, default: 6 } }
        - { name: seed, in: query, schema: { type: integer, minimum: 0, default: 0 } }
        - { name: hz, in: query, description: 'frame rate; 2.5 is the model grid', schema: { type: number, minimum: 0.1, maximum: 100, default: 2.5 } }
        - { name: history_s, in: query, description: 'seconds from the first frame to the last (the model needs 2.8; more gives a recording whose later frames can serve as the true future)', schema: { type: number, minimum: 0, maximum: 120, default: 2.8 } }
        - { name: t0, in: query, description: 'time of the last frame', schema: { type: number, minimum: -1e10, maximum: 1e10, default: 1000 } }
        - { name: num_samples, in: query, description: 'written into the scene', schema: { type: integer, minimum: 1, maximum: 100, default: 20 } }
      responses:
        '401': { $ref: '#/components/responses/Unauthorized' }
        '200':
          description: The scene.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/PredictRequest' }
        '400': { $ref: '#/components/responses/BadRequest' }
        '422': { $ref: '#/components/responses/Unprocessable' }
        '503': { $ref: '#/components/responses/Unavailable' }
components:
  securitySchemes:
    apiKey:
      type: http
      scheme: bearer
      description: 'Only when the server runs with `--api-keys-file`; /healthz, /readyz, /openapi.yaml and / never need it.'
  headers:
    Retry-After:
      description: Seconds to wait before retrying.
      schema: { type: integer, minimum: 0 }
    X-Request-Id:
      description: The request id the client sent, or one the server made; also in the server's logs.
      schema: { type: string }
  responses:
    BadRequest:
      description: 'Malformed JSON (`malformed_json`) or a body (or query) that does not fit the schema (`invalid_request`, with the path).'
      content: { application/json: { schema: { $ref: '#/components/schemas/Error' } } }
    NotFound:
      description: 'Unknown model (`unknown_model`) or route (`route_not_found`).'
      content: { application/json: { schema: { $ref: '#/components/schemas/Error' } } }
    Unauthorized:
      description: 'With `--api-keys-file`: no `Authorization: Bearer <key>` (`api_key_missing`) or a key the server does not have (`api_key_unknown`). Without keys, never.'
      headers:
        WWW-Authenticate: { schema: { type: string } }
      content: { application/json: { schema: { $ref: '#/components/schemas/Error' } } }
    Timeout:
      description: 'The body did not arrive in time, or arrived slower than `--min-body-rate` (`body_timeout`).'
      content: { application/json: { schema: { $ref: '#/components/schemas/Error' } } }
    TooLarge:
      description: 'The body exceeds the size limit (`body_too_large`).'
      content: { application/json: { schema: { $ref: '#/components/schemas/Error' } } }
    Unprocessable:
      description: 'A scene that breaks a rule; the code says which one.'
      content: { application/json: { schema: { $ref: '#/components/schemas/Error' } } }
    Internal:
      description: 'A bug (`internal`, `inference_failed`); logged with the request id.'
      content: { application/json: { schema: { $ref: '#/components/schemas/Error' } } }
    Unavailable:
      description: 'At capacity (`overloaded`) or shutting down (`shutting_down`); retry after Retry-After seconds.'
      headers:
        Retry-After: { $ref: '#/components/headers/Retry-After' }
      content: { application/json: { schema: { $ref: '#/components/schemas/Error' } } }
  schemas:
    AgentId:
      description: 'As the caller spells it; 1 and "1" are different ids.'
      oneOf:
        - { type: integer }
        - { type: string }
    Agent:
      type: object
      additionalProperties: false
      required: [id, type, x, y]
      properties:
        id: { $ref: '#/components/schemas/AgentId' }
        type:
          type: string
          description: 'pedestrian, vehicle, cyclist or other; cyclists and others are reported in `skipped`. Anything else is 422 unknown_agent_type.'
          examples: [pedestrian, vehicle, cyclist, other]
        x: { type: number, description: 'metres, |x| <= 1e5' }
        y: { type: number, description: 'metres, |y| <= 1e5' }
    Frame:
      type: object
      additionalProperties: false
      required: [t, agents]
      properties:
        t: { type: number, description: 'seconds; strictly increasing from frame to frame' }
        agents:
          type: array
          items: { $ref: '#/components/schemas/Agent' }
          description: 'ids unique within the frame; at most 2000 agents (configurable)'
    PredictRequest:
      type: object
      additionalProperties: false
      required: [frames]
      properties:
        model: { type: string, description: 'a loaded model; the server default when absent' }
        num_samples: { type: integer, minimum: 1, maximum: 100, default: 20 }
        seed:
          type: integer
          minimum: 0
          description: 'noise seed; drawn (below 2^53) and returned when absent, so that every answer can be reproduced'
        frames:
          type: array
          items: { $ref: '#/components/schemas/Frame' }
          description: 'oldest first, covering at least t0 - 2.8 s; at most 600 frames (configurable)'
    BatchRequest:
      type: object
      additionalProperties: false
      required: [scenes]
      properties:
        scenes:
          type: array
          maxItems: 64
          items: { $ref: '#/components/schemas/PredictRequest' }
    Point:
      type: array
      items: { type: number }
      minItems: 2
      maxItems: 2
    Trajectory:
      type: array
      items: { $ref: '#/components/schemas/Point' }
      minItems: 12
      maxItems: 12
    PedestrianForecast:
      type: object
      additionalProperties: false
      required: [id, observed_steps, mean, samples]
      properties:
        id: { $ref: '#/components/schemas/AgentId' }
        observed_steps:
          type: integer
          minimum: 2
          maximum: 8
          description: 'observation steps that came from the frames (observed or interpolated); earlier ones were extrapolated at constant velocity'
        mean: { $ref: '#/components/schemas/Trajectory' }
        samples:
          type: array
          items: { $ref: '#/components/schemas/Trajectory' }
    Skipped:
      type: object
      additionalProperties: false
      required: [id, type, reason]
      properties:
        id: { $ref: '#/components/schemas/AgentId' }
        type: { type: string }
        reason:
          type: string
          enum: [not_observed_at_t0, too_few_observed_steps, unsupported_type]
    Forecast:
      type: object
      additionalProperties: false
      required: [model, model_version, dt, t0, horizon, num_samples, seed, pedestrians, skipped]
      properties:
        model: { type: string }
        model_version: { type: string, pattern: '^[0-9a-f]{12}$' }
        dt: { type: number, const: 0.4 }
        t0: { type: number }
        horizon:
          type: array
          items: { type: number }
          minItems: 12
          maxItems: 12
        num_samples: { type: integer, minimum: 1, maximum: 100 }
        seed: { type: integer, minimum: 0 }
        pedestrians:
          type: array
          items: { $ref: '#/components/schemas/PedestrianForecast' }
        skipped:
          type: array
          items: { $ref: '#/components/schemas/Skipped' }
    BatchResponse:
      type: object
      additionalProperties: false
      required: [results]
      properties:
        results:
          type: array
          items:
            oneOf:
              - { $ref: '#/components/schemas/Forecast' }
              - { $ref: '#/components/schemas/Error' }
    ModelInfo:
      type: object
      additionalProperties: false
      required: [name, version, description, uses_vehicles, uses_social, stochastic, obs_len, pred_len, dt, trained_on, noise_dim]
      properties:
        name: { type: string }
        version: { type: string, pattern: '^[0-9a-f]{12}$', description: 'first 12 hex digits of the file sha256' }
        description: { type: string }
        uses_vehicles: { type: boolean }
        uses_social: { type: boolean }
        stochastic: { type: boolean }
        obs_len: { type: integer, const: 8 }
        pred_len: { type: integer, const: 12 }
        dt: { type: number, const: 0.4 }
        trained_on: { type: string }
        noise_dim: { type: integer, minimum: 1 }
    ModelList:
      type: object
      additionalProperties: false
      required: [default, models]
      properties:
        default: { type: string }
        models:
          type: array
          items: { $ref: '#/components/schemas/ModelInfo' }
    Error:
      type: object
      additionalProperties: false
      required: [error]
      properties:
        error:
          type: object
          additionalProperties: false
          required: [code, message, details]
          properties:
            code:
              type: string
              enum:
                - malformed_json
                - invalid_request
                - body_too_large
                - body_timeout
                - route_not_found
                - method_not_allowed
                - api_key_missing
                - api_key_unknown
                - unknown_model
                - num_samples_out_of_range
                - no_frames
                - too_many_frames
                - too_many_agents
                - too_many_pedestrians
                - too_many_vehicles
                - too_many_scenes
                - scene_too_costly
                - too_many_pairs
                - non_finite_number
                - timestamps_not_increasing
                - timestamp_out_of_range
                - time_unit_suspect
                - coordinate_out_of_range
                - duplicate_agent_id
                - unknown_agent_type
                - insufficient_history
                - parameter_out_of_range
                - overloaded
                - shutting_down
                - inference_timeout
                - inference_failed
                - internal
            message: { type: string }
            details:
              type: array
              items:
                type: object
                additionalProperties: false
                required: [path, reason]
                properties:
                  path: { type: string, examples: ['frames[3].agents[2].x'] }
                  reason: { type: string }
      example:
        error:
          code: coordinate_out_of_range
          message: 'frames[3].agents[2].x is 250000 m, outside the supported range of ±100000 m'
          details: [ { path: 'frames[3].agents[2].x', reason: 'must be within ±100000 m' } ]

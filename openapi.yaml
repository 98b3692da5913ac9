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

    Compression: every answer of 32 bytes or more comes in gzip or zstd when `Accept-Encoding` names one
    (`Content-Encoding` says which; `Vary: Accept-Encoding`). Request bodies may be sent in gzip or zstd
    (`Content-Encoding`); the size limit (413 `body_too_large`) applies to the decoded body, and another coding
    is refused with 415 `unsupported_content_encoding`.
    Tracing: with `--otlp-endpoint`, a W3C `traceparent` header makes the request's spans part of the caller's trace.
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
          application/x-protobuf:
            schema: { type: string, format: binary, description: 'a pedcast.v1.PredictRequest (proto/pedcast/v1/predictor.proto), as gRPC takes it; bytes that are not one are 400 invalid_request' }
          application/json:
            schema: { $ref: '#/components/schemas/PredictRequest' }
            # Tests hold these to the server: each is answered 200 with a Forecast (tests/it/openapi.rs), the synth ones
            # are what their command writes, and schemathesis starts from them (tests/it/conformance.rs).
            examples:
              minimal:
                summary: 'One pedestrian and one vehicle, three frames 1.4 s apart (resampled onto the 0.4 s steps).'
                value: &minimal
                  num_samples: 2
                  seed: 7
                  frames:
                    - { t: 0.0, agents: [ { id: a, type: pedestrian, x: 0.0, y: 0.0 }, { id: 9, type: vehicle, x: -20.0, y: 3.0 } ] }
                    - { t: 1.4, agents: [ { id: a, type: pedestrian, x: 1.8, y: 0.1 }, { id: 9, type: vehicle, x: -6.0, y: 3.0 } ] }
                    - { t: 2.8, agents: [ { id: a, type: pedestrian, x: 3.6, y: 0.2 }, { id: 9, type: vehicle, x: 8.0, y: 3.0 } ] }
              skipped:
                summary: 'A named model; a cyclist and a pedestrian who left before t0 are listed in `skipped`.'
                value: &skipped
                  model: linear
                  num_samples: 1
                  seed: 1
                  frames:
                    - { t: 0.0, agents: [ { id: 1, type: pedestrian, x: 0.0, y: 0.0 }, { id: c, type: cyclist, x: 5.0, y: 5.0 }, { id: gone, type: pedestrian, x: 9.0, y: 0.0 } ] }
                    - { t: 1.4, agents: [ { id: 1, type: pedestrian, x: 0.0, y: 1.7 }, { id: c, type: cyclist, x: 9.0, y: 5.0 }, { id: gone, type: pedestrian, x: 9.0, y: 1.5 } ] }
                    - { t: 2.8, agents: [ { id: 1, type: pedestrian, x: 0.0, y: 3.5 }, { id: c, type: cyclist, x: 13.0, y: 5.0 } ] }
              just-appeared:
                summary: 'A pedestrian first seen 0.7 s before t0: two steps interpolated, one of them within 0.2 s of an observation (observed_steps 1).'
                value:
                  model: linear
                  num_samples: 1
                  seed: 1
                  frames:
                    - { t: 0.0, agents: [ { id: v, type: vehicle, x: 0.0, y: 0.0 } ] }
                    - { t: 2.1, agents: [ { id: a, type: pedestrian, x: 0.0, y: 0.0 } ] }
                    - { t: 2.8, agents: [ { id: a, type: pedestrian, x: 1.0, y: 0.0 } ] }
              synth-2.5hz:
                summary: 'pedcast synth --pedestrians 3 --vehicles 2 --seed 1 --num-samples 4'
                value:
                  num_samples: 4
                  seed: 1
                  frames:
                    - {"t": 997.2, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.788, "y": 3.827}, {"id": "ped-1", "type": "pedestrian", "x": 8.389, "y": -1.569}, {"id": "ped-2", "type": "pedestrian", "x": 8.267, "y": -0.677}, {"id": "veh-0", "type": "vehicle", "x": -1.396, "y": -16.593}, {"id": "veh-1", "type": "vehicle", "x": 14.689, "y": -11.003}]}
                    - {"t": 997.6, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.651, "y": 4.342}, {"id": "ped-1", "type": "pedestrian", "x": 8.673, "y": -1.141}, {"id": "ped-2", "type": "pedestrian", "x": 7.661, "y": -1.058}, {"id": "veh-0", "type": "vehicle", "x": -1.396, "y": -15.035}, {"id": "veh-1", "type": "vehicle", "x": 10.205, "y": -11.003}]}
                    - {"t": 998.0, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.548, "y": 4.824}, {"id": "ped-1", "type": "pedestrian", "x": 8.919, "y": -0.675}, {"id": "ped-2", "type": "pedestrian", "x": 7.029, "y": -1.357}, {"id": "veh-0", "type": "vehicle", "x": -1.396, "y": -13.477}, {"id": "veh-1", "type": "vehicle", "x": 5.721, "y": -11.003}]}
                    - {"t": 998.4, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.411, "y": 5.29}, {"id": "ped-1", "type": "pedestrian", "x": 9.164, "y": -0.269}, {"id": "ped-2", "type": "pedestrian", "x": 6.417, "y": -1.693}, {"id": "veh-0", "type": "vehicle", "x": -1.396, "y": -11.919}, {"id": "veh-1", "type": "vehicle", "x": 1.236, "y": -11.003}]}
                    - {"t": 998.8, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.365, "y": 5.797}, {"id": "ped-1", "type": "pedestrian", "x": 9.403, "y": 0.131}, {"id": "ped-2", "type": "pedestrian", "x": 5.764, "y": -2.055}, {"id": "veh-0", "type": "vehicle", "x": -1.396, "y": -10.361}, {"id": "veh-1", "type": "vehicle", "x": -3.248, "y": -11.003}]}
                    - {"t": 999.2, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.279, "y": 6.27}, {"id": "ped-1", "type": "pedestrian", "x": 9.637, "y": 0.523}, {"id": "ped-2", "type": "pedestrian", "x": 5.109, "y": -2.362}, {"id": "veh-0", "type": "vehicle", "x": -1.396, "y": -8.803}, {"id": "veh-1", "type": "vehicle", "x": -7.733, "y": -11.003}]}
                    - {"t": 999.6, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.151, "y": 6.762}, {"id": "ped-1", "type": "pedestrian", "x": 9.916, "y": 0.971}, {"id": "ped-2", "type": "pedestrian", "x": 4.532, "y": -2.744}, {"id": "veh-0", "type": "vehicle", "x": -1.396, "y": -7.245}, {"id": "veh-1", "type": "vehicle", "x": -12.217, "y": -11.003}]}
                    - {"t": 1000.0, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -15.975, "y": 7.249}, {"id": "ped-1", "type": "pedestrian", "x": 10.296, "y": 1.36}, {"id": "ped-2", "type": "pedestrian", "x": 3.917, "y": -3.223}, {"id": "veh-0", "type": "vehicle", "x": -1.396, "y": -5.687}, {"id": "veh-1", "type": "vehicle", "x": -16.702, "y": -11.003}]}
              synth-10hz:
                summary: 'pedcast synth --pedestrians 2 --vehicles 1 --seed 3 --hz 10 --num-samples 2'
                value:
                  num_samples: 2
                  seed: 3
                  frames:
                    - {"t": 997.2, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.728, "y": -7.078}, {"id": "ped-1", "type": "pedestrian", "x": 12.375, "y": -11.844}, {"id": "veh-0", "type": "vehicle", "x": 2.774, "y": 9.248}]}
                    - {"t": 997.3, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.601, "y": -6.986}, {"id": "ped-1", "type": "pedestrian", "x": 12.418, "y": -11.691}, {"id": "veh-0", "type": "vehicle", "x": 3.332, "y": 9.248}]}
                    - {"t": 997.4, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.52, "y": -6.923}, {"id": "ped-1", "type": "pedestrian", "x": 12.446, "y": -11.559}, {"id": "veh-0", "type": "vehicle", "x": 3.891, "y": 9.248}]}
                    - {"t": 997.5, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.397, "y": -6.871}, {"id": "ped-1", "type": "pedestrian", "x": 12.434, "y": -11.379}, {"id": "veh-0", "type": "vehicle", "x": 4.449, "y": 9.248}]}
                    - {"t": 997.6, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.244, "y": -6.761}, {"id": "ped-1", "type": "pedestrian", "x": 12.46, "y": -11.294}, {"id": "veh-0", "type": "vehicle", "x": 5.008, "y": 9.248}]}
                    - {"t": 997.7, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.201, "y": -6.734}, {"id": "ped-1", "type": "pedestrian", "x": 12.485, "y": -11.131}, {"id": "veh-0", "type": "vehicle", "x": 5.566, "y": 9.248}]}
                    - {"t": 997.8, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -16.065, "y": -6.606}, {"id": "ped-1", "type": "pedestrian", "x": 12.515, "y": -11.003}, {"id": "veh-0", "type": "vehicle", "x": 6.125, "y": 9.248}]}
                    - {"t": 997.9, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -15.943, "y": -6.528}, {"id": "ped-1", "type": "pedestrian", "x": 12.528, "y": -10.885}, {"id": "veh-0", "type": "vehicle", "x": 6.683, "y": 9.248}]}
                    - {"t": 998.0, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -15.849, "y": -6.421}, {"id": "ped-1", "type": "pedestrian", "x": 12.576, "y": -10.747}, {"id": "veh-0", "type": "vehicle", "x": 7.242, "y": 9.248}]}
                    - {"t": 998.1, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -15.715, "y": -6.317}, {"id": "ped-1", "type": "pedestrian", "x": 12.577, "y": -10.582}, {"id": "veh-0", "type": "vehicle", "x": 7.8, "y": 9.248}]}
                    - {"t": 998.2, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -15.621, "y": -6.284}, {"id": "ped-1", "type": "pedestrian", "x": 12.616, "y": -10.457}, {"id": "veh-0", "type": "vehicle", "x": 8.359, "y": 9.248}]}
                    - {"t": 998.3, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -15.515, "y": -6.175}, {"id": "ped-1", "type": "pedestrian", "x": 12.613, "y": -10.301}, {"id": "veh-0", "type": "vehicle", "x": 8.918, "y": 9.248}]}
                    - {"t": 998.4, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -15.428, "y": -6.089}, {"id": "ped-1", "type": "pedestrian", "x": 12.651, "y": -10.216}, {"id": "veh-0", "type": "vehicle", "x": 9.476, "y": 9.248}]}
                    - {"t": 998.5, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -15.303, "y": -6.006}, {"id": "ped-1", "type": "pedestrian", "x": 12.622, "y": -10.054}, {"id": "veh-0", "type": "vehicle", "x": 10.035, "y": 9.248}]}
                    - {"t": 998.6, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -15.173, "y": -5.863}, {"id": "ped-1", "type": "pedestrian", "x": 12.64, "y": -9.897}, {"id": "veh-0", "type": "vehicle", "x": 10.593, "y": 9.248}]}
                    - {"t": 998.7, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -15.163, "y": -5.769}, {"id": "ped-1", "type": "pedestrian", "x": 12.637, "y": -9.76}, {"id": "veh-0", "type": "vehicle", "x": 11.152, "y": 9.248}]}
                    - {"t": 998.8, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -14.99, "y": -5.647}, {"id": "ped-1", "type": "pedestrian", "x": 12.644, "y": -9.6}, {"id": "veh-0", "type": "vehicle", "x": 11.71, "y": 9.248}]}
                    - {"t": 998.9, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -14.915, "y": -5.593}, {"id": "ped-1", "type": "pedestrian", "x": 12.69, "y": -9.525}, {"id": "veh-0", "type": "vehicle", "x": 12.269, "y": 9.248}]}
                    - {"t": 999.0, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -14.801, "y": -5.492}, {"id": "ped-1", "type": "pedestrian", "x": 12.678, "y": -9.353}, {"id": "veh-0", "type": "vehicle", "x": 12.827, "y": 9.248}]}
                    - {"t": 999.1, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -14.687, "y": -5.454}, {"id": "ped-1", "type": "pedestrian", "x": 12.711, "y": -9.237}, {"id": "veh-0", "type": "vehicle", "x": 13.386, "y": 9.248}]}
                    - {"t": 999.2, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -14.534, "y": -5.371}, {"id": "ped-1", "type": "pedestrian", "x": 12.749, "y": -9.038}, {"id": "veh-0", "type": "vehicle", "x": 13.944, "y": 9.248}]}
                    - {"t": 999.3, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -14.43, "y": -5.269}, {"id": "ped-1", "type": "pedestrian", "x": 12.761, "y": -8.932}, {"id": "veh-0", "type": "vehicle", "x": 14.503, "y": 9.248}]}
                    - {"t": 999.4, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -14.304, "y": -5.198}, {"id": "ped-1", "type": "pedestrian", "x": 12.789, "y": -8.828}, {"id": "veh-0", "type": "vehicle", "x": 15.061, "y": 9.248}]}
                    - {"t": 999.5, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -14.183, "y": -5.122}, {"id": "ped-1", "type": "pedestrian", "x": 12.835, "y": -8.667}, {"id": "veh-0", "type": "vehicle", "x": 15.62, "y": 9.248}]}
                    - {"t": 999.6, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -14.08, "y": -5.056}, {"id": "ped-1", "type": "pedestrian", "x": 12.853, "y": -8.569}, {"id": "veh-0", "type": "vehicle", "x": 16.178, "y": 9.248}]}
                    - {"t": 999.7, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -13.909, "y": -5.029}, {"id": "ped-1", "type": "pedestrian", "x": 12.885, "y": -8.397}, {"id": "veh-0", "type": "vehicle", "x": 16.737, "y": 9.248}]}
                    - {"t": 999.8, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -13.799, "y": -4.895}, {"id": "ped-1", "type": "pedestrian", "x": 12.96, "y": -8.286}, {"id": "veh-0", "type": "vehicle", "x": 17.295, "y": 9.248}]}
                    - {"t": 999.9, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -13.712, "y": -4.84}, {"id": "ped-1", "type": "pedestrian", "x": 12.943, "y": -8.135}, {"id": "veh-0", "type": "vehicle", "x": 17.854, "y": 9.248}]}
                    - {"t": 1000.0, "agents": [{"id": "ped-0", "type": "pedestrian", "x": -13.551, "y": -4.751}, {"id": "ped-1", "type": "pedestrian", "x": 12.989, "y": -7.988}, {"id": "veh-0", "type": "vehicle", "x": 18.412, "y": 9.248}]}
      responses:
        '401': { $ref: '#/components/responses/Unauthorized' }
        '200':
          description: 'The forecast: JSON, or with `Accept: application/x-protobuf` (preferred over JSON by q) the pedcast.v1.PredictResponse gRPC answers, byte for byte; `Vary: Accept`. Errors of such a request are the google.rpc.Status gRPC would send (ErrorInfo, BadRequest, RetryInfo), in protobuf, under the same HTTP status.'
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Forecast' }
            application/x-protobuf:
              schema: { type: string, format: binary }
        '400': { $ref: '#/components/responses/BadRequest' }
        '404': { $ref: '#/components/responses/NotFound' }
        '406': { $ref: '#/components/responses/NotAcceptable' }
        '408': { $ref: '#/components/responses/Timeout' }
        '413': { $ref: '#/components/responses/TooLarge' }
        '415': { $ref: '#/components/responses/UnsupportedEncoding' }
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
            examples:
              two-scenes:
                summary: 'Two of the single-scene examples.'
                value: { scenes: [ *minimal, *skipped ] }
      responses:
        '401': { $ref: '#/components/responses/Unauthorized' }
        '200':
          description: 'One result per scene, in order: a forecast or an error.'
          content:
            application/json:
              schema: { $ref: '#/components/schemas/BatchResponse' }
        '400': { $ref: '#/components/responses/BadRequest' }
        '406': { $ref: '#/components/responses/NotAcceptable' }
        '408': { $ref: '#/components/responses/Timeout' }
        '413': { $ref: '#/components/responses/TooLarge' }
        '415': { $ref: '#/components/responses/UnsupportedMedia' }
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
  /v1/admin/reload:
    post:
      operationId: reloadModels
      summary: 'Reloads the models folder, as SIGHUP does, and answers when it is done. Only with `--admin-routes` (else 404 `route_not_found`), behind the API keys when there are any.'
      description: 'New and changed files are loaded and checked against the contract; the new set goes into service whole, and requests in flight finish on the model they started with. If any file fails, the models in service stay and the answer is 409 `models_not_reloaded` with the reason naming the file. The outcome is also `last_reload` in `GET /v1/models`. Also re-reads `--api-keys-file`.'
      responses:
        '401': { $ref: '#/components/responses/Unauthorized' }
        '200':
          description: The new set is in service.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/ReloadStatus' }
        '404': { $ref: '#/components/responses/NotFound' }
        '409': { $ref: '#/components/responses/Conflict' }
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
            # The schema of the parsed document, as a YAML-reading client (schemathesis is one) sees it.
            application/yaml:
              schema: { type: object, required: [openapi, info, paths, components] }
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
        - { name: pedestrians, in: query, description: 'beyond the server limit (--max-pedestrians) is 422 too_many_pedestrians', schema: { type: integer, minimum: 0, maximum: 18446744073709551615, default: 12 } }
        - { name: vehicles, in: query, description: 'beyond the server limit (--max-vehicles) is 422 too_many_vehicles', schema: { type: integer, minimum: 0, maximum: 18446744073709551615, default: 6 } }
        - { name: seed, in: query, schema: { type: integer, minimum: 0, maximum: 18446744073709551615, default: 0 } }
        - { name: hz, in: query, description: 'frame rate; 2.5 is the model grid', schema: { type: number, minimum: 0.1, maximum: 100, default: 2.5 } }
        - { name: history_s, in: query, description: 'seconds from the first frame to the last (the model needs 2.8; more gives a recording whose later frames can serve as the true future)', schema: { type: number, minimum: 0, maximum: 120, default: 2.8 } }
        - { name: t0, in: query, description: 'time of the last frame; the first, t0 - history_s, must not be below -1e10 either (422 parameter_out_of_range)', schema: { type: number, minimum: -1e10, maximum: 1e10, default: 1000 } }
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
  # Each status with the codes it answers (the mapping is the server's ErrorKind → status, in http::status_of):
  # schemathesis holds every error answer to these.
  responses:
    BadRequest:
      description: 'Malformed JSON (`malformed_json`) or a body (or query) that does not fit the schema (`invalid_request`, with the path). `invalid_tensor` is the code of the Open Inference Protocol''s routes (`/v2/...`, specified by that protocol, not here), listed so that every code of the core is under its status.'
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [malformed_json, invalid_request, invalid_tensor] } } } } }
    NotFound:
      description: 'Unknown model (`unknown_model`), a `name@version` whose version is not the loaded one (`model_version_not_loaded`), or an unknown route (`route_not_found`).'
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [unknown_model, model_version_not_loaded, route_not_found] } } } } }
    Conflict:
      description: 'A reload of the models folder failed: a file cannot be loaded or breaks the contract, so nothing changed (`models_not_reloaded`, naming the file).'
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [models_not_reloaded] } } } } }
    Unauthorized:
      description: 'With `--api-keys-file`: no `Authorization: Bearer <key>` (`api_key_missing`) or a key the server does not have (`api_key_unknown`). Without keys, never.'
      headers:
        WWW-Authenticate: { schema: { type: string } }
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [api_key_missing, api_key_unknown] } } } } }
    Timeout:
      description: 'The body did not arrive in time, or arrived slower than `--min-body-rate` (`body_timeout`).'
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [body_timeout] } } } } }
    TooLarge:
      description: 'The body exceeds the size limit (`body_too_large`); for a gzip or zstd body, its decoded size does.'
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [body_too_large] } } } } }
    UnsupportedEncoding:
      description: 'The body comes in a content coding other than gzip or zstd (`unsupported_content_encoding`); `Accept-Encoding` lists those taken.'
      headers:
        Accept-Encoding: { schema: { type: string, const: 'gzip, zstd' } }
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [unsupported_content_encoding] } } } } }
    NotAcceptable:
      description: '`Accept` takes neither JSON (nor `*/*`) nor, on /v1/predict, protobuf (`not_acceptable`); the batch route answers JSON only.'
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [not_acceptable] } } } } }
    UnsupportedMedia:
      description: 'The body comes in a content coding other than gzip or zstd (`unsupported_content_encoding`; `Accept-Encoding` lists those taken), or as protobuf, which the batch route does not take (`unsupported_media_type`).'
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [unsupported_content_encoding, unsupported_media_type] } } } } }
    Unprocessable:
      description: 'A scene that breaks a rule; the code says which one.'
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [num_samples_out_of_range, no_frames, too_many_frames, too_many_agents, too_many_pedestrians, too_many_vehicles, too_many_scenes, scene_too_costly, too_many_pairs, non_finite_number, timestamps_not_increasing, timestamp_out_of_range, time_unit_suspect, coordinate_out_of_range, duplicate_agent_id, unknown_agent_type, insufficient_history, parameter_out_of_range, invalid_output, invalid_plan] } } } } }
    Internal:
      description: 'A bug (`internal`, `inference_failed`); logged with the request id.'
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [internal, inference_failed] } } } } }
    Unavailable:
      description: 'At capacity (`overloaded`), shutting down (`shutting_down`) or stopped at the inference deadline (`inference_timeout`); retry after Retry-After seconds.'
      headers:
        Retry-After: { $ref: '#/components/headers/Retry-After' }
      content:
        application/json:
          schema:
            allOf:
              - { $ref: '#/components/schemas/Error' }
              - { properties: { error: { properties: { code: { enum: [overloaded, shutting_down, inference_timeout] } } } } }
  schemas:
    AgentId:
      description: 'As the caller spells it; 1 and "1" are different ids.'
      oneOf:
        - { type: integer, minimum: -9223372036854775808, maximum: 9223372036854775807 }
        - { type: string }
    Agent:
      type: object
      additionalProperties: false
      required: [id, type, x, y]
      properties:
        id: { $ref: '#/components/schemas/AgentId' }
        type:
          type: string
          enum: [pedestrian, vehicle, cyclist, other]
          description: 'cyclists and others are reported in `skipped`. Anything else is 422 unknown_agent_type.'
        x: { type: number, minimum: -100000, maximum: 100000, description: 'metres; beyond ±1e5 is 422 coordinate_out_of_range' }
        y: { type: number, minimum: -100000, maximum: 100000, description: 'metres; beyond ±1e5 is 422 coordinate_out_of_range' }
    Frame:
      type: object
      additionalProperties: false
      required: [t, agents]
      properties:
        t:
          type: number
          minimum: -1e10
          maximum: 1e10
          description: 'seconds; strictly increasing from frame to frame (422 timestamps_not_increasing); beyond ±1e10 is 422 timestamp_out_of_range'
        agents:
          type: array
          items: { $ref: '#/components/schemas/Agent' }
          description: 'ids unique within the frame; at most 4096 agents (configurable)'
    PredictRequest:
      type: object
      additionalProperties: false
      required: [frames]
      properties:
        # null is absent for the three optional fields: clients that write every field of their request type
        # (null for None) get the defaults.
        model: { type: [string, 'null'], description: 'a loaded model (404 unknown_model otherwise), or name@version to be sure which file answers (a prefix of at least 4 hex digits of the version GET /v1/models reports; 404 model_version_not_loaded otherwise); the server default when absent or null' }
        num_samples:
          type: [integer, 'null']
          minimum: 1
          maximum: 100
          default: 20
          description: 'absent or null: 20; outside 1..100 is 422 num_samples_out_of_range'
        seed:
          type: [integer, 'null']
          minimum: 0
          maximum: 18446744073709551615
          description: 'noise seed (64 bits); drawn (below 2^53) and returned when absent or null, so that every answer can be reproduced'
        frames:
          type: array
          minItems: 1
          items: { $ref: '#/components/schemas/Frame' }
          description: 'oldest first, covering at least t0 - 2.8 s; at most 600 frames (configurable)'
        output: { $ref: '#/components/schemas/OutputOptions' }
        plans:
          type: array
          maxItems: 16
          items: { $ref: '#/components/schemas/Plan' }
          description: 'vehicles'' planned futures, which output.conflicts scores each pedestrian against (and a model whose uses_plans is true reads); each error is 422 invalid_plan at its path (plans[i].path[k][0], …)'
        alternatives: { $ref: '#/components/schemas/Alternatives' }
    Alternatives:
      type: [object, 'null']
      additionalProperties: false
      required: [vehicle, paths]
      description: 'other paths of one vehicle, each answered with a forecast of its own (Forecast.alternatives): alternative k is the request with paths[k] as that vehicle''s plan (in place of its plan, whose footprint it keeps, or as one more plan) and the same seed, byte for byte; each counts as one more scene in the limits and the running budget. Errors are 422 invalid_plan at alternatives.vehicle, alternatives.paths, alternatives.paths[k][j][axis]'
      properties:
        vehicle: { type: string, minLength: 1, description: 'an observed vehicle''s id, or another (the planner''s own vehicle); not that of a pedestrian, cyclist or other agent in the frames' }
        paths:
          type: array
          minItems: 1
          maxItems: 8
          items:
            type: array
            items: { $ref: '#/components/schemas/Point' }
            minItems: 12
            maxItems: 12
          description: 'each a plan''s path: the vehicle''s positions at the 12 horizon times'
    AlternativeForecast:
      type: object
      additionalProperties: false
      required: [index, pedestrians]
      properties:
        index: { type: integer, minimum: 0, maximum: 7, description: 'the path''s index in the request''s alternatives.paths' }
        pedestrians:
          type: array
          items: { $ref: '#/components/schemas/PedestrianForecast' }
          description: 'each pedestrian''s forecast (with its conflicts) as conditioned on that path'
    Plan:
      type: object
      additionalProperties: false
      required: [id, path]
      properties:
        id: { type: string, minLength: 1, description: 'an observed vehicle''s id (as text) makes this that vehicle''s plan, in place of its constant-velocity extrapolation; any other id that is no pedestrian''s, cyclist''s or other agent''s in the frames is a vehicle of its own (e.g. the planner''s); unique among the plans' }
        path:
          type: array
          items: { $ref: '#/components/schemas/Point' }
          minItems: 12
          maxItems: 12
          description: 'where the vehicle will be at the forecast''s 12 horizon times, in the caller''s frame (metres within ±100000); its heading is the path''s direction'
        footprint: { $ref: '#/components/schemas/Footprint' }
    Footprint:
      type: [object, 'null']
      additionalProperties: false
      required: [length, width]
      description: 'the vehicle''s outline; absent: 4.5 m × 1.8 m, a passenger car'
      properties:
        length: { type: number, exclusiveMinimum: 0, maximum: 30, description: 'metres along the heading' }
        width: { type: number, exclusiveMinimum: 0, maximum: 30, description: 'metres across it' }
    ConflictOptions:
      type: [object, 'null']
      additionalProperties: false
      description: 'each pedestrian''s conflicts with every vehicle observed at t0 (its plan, else its last velocity held) and every plan of a vehicle not observed (README, "Conflicts"); 422 invalid_output at output.conflicts.margin / .threshold out of range'
      properties:
        margin: { type: [number, 'null'], minimum: 0, maximum: 10, default: 0.5, description: 'metres the footprint is grown by on every side: half a shoulder width plus the error of a tracked centre' }
        threshold: { type: [number, 'null'], minimum: 0, exclusiveMaximum: 1, default: 0.05, description: 'the probability a step''s must exceed to be first_step: with 20 samples, at least two' }
    Conflict:
      type: object
      additionalProperties: false
      required: [vehicle, source, probability, per_step, min_distance, sample_share, sample_share_per_step, calibrated]
      properties:
        vehicle: { type: string }
        source: { type: string, enum: [plan, constant_velocity], description: 'the request''s plan of that id, or an observed vehicle''s last velocity held for 4.8 s' }
        probability: { type: number, minimum: 0, maximum: 1, description: 'the probability that the pedestrian is inside the vehicle''s footprint (centred on its position, along its heading), grown by the margin, at some step: sample_share through the model''s conflict_calibration where calibrated, else sample_share itself. Never below a per_step value. How far it holds on held-back data: models/MODELS.md, "Conflicts"' }
        per_step:
          type: array
          items: { type: number, minimum: 0, maximum: 1 }
          minItems: 12
          maxItems: 12
          description: 'the same probability at each of the 12 steps, of sample_share_per_step'
        first_step: { type: integer, minimum: 1, maximum: 12, description: 'the first step (1 = t0 + 0.4 s) whose per_step probability exceeds the threshold; absent when none does' }
        min_distance: { type: number, minimum: 0, description: 'the smallest distance over samples and steps from the pedestrian to the footprint (not grown), metres; 0 where a sample is inside it' }
        sample_share: { type: number, minimum: 0, maximum: 1, description: 'the share of the samples in which the pedestrian is inside the grown footprint at some step, as measured' }
        sample_share_per_step:
          type: array
          items: { type: number, minimum: 0, maximum: 1 }
          minItems: 12
          maxItems: 12
          description: 'the share at each of the 12 steps'
        calibrated: { type: boolean, description: 'whether probability and per_step are calibrated: the model has a conflict_calibration and the conflict is at the footprint (4.5 m x 1.8 m) and margin (0.5 m) it was fitted at; false: they equal the shares' }
    OutputOptions:
      type: [object, 'null']
      additionalProperties: false
      description: 'what each pedestrian''s forecast carries besides `mean`; absent or null: the samples only. An unknown option or a bad value is 422 invalid_output, naming the field'
      properties:
        samples: { type: [boolean, 'null'], default: true, description: 'the raw samples; false leaves them out' }
        modes:
          type: [integer, 'null']
          minimum: 1
          maximum: 6
          description: 'at most this many modes per pedestrian, and at most num_samples (422 invalid_output at output.modes otherwise): the samples reduced by non-maximum suppression on their endpoints (1.5 m), each with a probability made from its share of the samples by the model''s calibration (mode_temperature and mode_distance_weight of GET /v1/models), the modes'' summing to 1, most probable first'
        gaussian: { type: [boolean, 'null'], default: false, description: 'a Gaussian per future step: mean, covariance and 90% ellipse' }
        worlds:
          type: [integer, 'null']
          minimum: 1
          maximum: 6
          description: 'at most this many scene-level modes (joint worlds; Argoverse 2''s one probability vector per scenario), and at most num_samples (422 invalid_output at output.worlds otherwise): the samples as worlds (sample s of every pedestrian) reduced by non-maximum suppression at 1.5 m on the mean over pedestrians of their endpoints'' distance, each with its share of the samples as probability, most probable first. Meant for a model whose joint (GET /v1/models) is true: for another, sample s of two pedestrians are unrelated draws'
        conflicts: { $ref: '#/components/schemas/ConflictOptions' }
    World:
      type: object
      additionalProperties: false
      required: [probability, sample, samples]
      properties:
        probability: { type: number, minimum: 0, maximum: 1, description: 'its share of the samples; the worlds of a forecast sum to 1' }
        sample: { type: integer, minimum: 0, description: 'the sample that makes this world: each pedestrian''s trajectory in it (its worlds, in this order) is its sample of this index' }
        samples:
          type: array
          items: { type: integer, minimum: 0 }
          description: 'indices of the samples this world stands for, ascending'
    Mode:
      type: object
      additionalProperties: false
      required: [probability, trajectory, samples]
      properties:
        probability: { type: number, minimum: 0, maximum: 1, description: 'from the mode''s share of the samples as the model''s mode_temperature says; the modes of a pedestrian sum to 1' }
        trajectory: { $ref: '#/components/schemas/Trajectory' }
        samples:
          type: array
          items: { type: integer, minimum: 0 }
          description: 'indices (into samples) of the samples this mode stands for, ascending'
    StepGaussian:
      type: object
      additionalProperties: false
      required: [mean, cov, ellipse_90, scale]
      properties:
        mean: { $ref: '#/components/schemas/Point' }
        scale: { type: number, exclusiveMinimum: 0, description: 'the variance scale cov carries: the model''s gaussian_scale at this step (GET /v1/models), fitted on DUT select so that the 90% ellipse holds 90% of true positions there; 1 without one. The samples'' own covariance is cov / scale' }
        cov:
          type: array
          description: '[[xx, xy], [xy, yy]] in m², the samples'' unbiased covariance times scale; zero for one sample or a deterministic model'
          items: { $ref: '#/components/schemas/Point' }
          minItems: 2
          maxItems: 2
        ellipse_90:
          type: object
          additionalProperties: false
          required: [semi_major, semi_minor, angle]
          description: 'the ellipse holding 90% of the Gaussian'
          properties:
            semi_major: { type: number, minimum: 0, description: metres }
            semi_minor: { type: number, minimum: 0, description: metres }
            angle: { type: number, description: 'of the major axis from +x, radians, in (−π/2, π/2]' }
    BatchRequest:
      type: object
      additionalProperties: false
      required: [scenes]
      properties:
        scenes:
          type: array
          maxItems: 64
          description: 'at most 64 (configurable; 422 too_many_scenes). A scene that is not a PredictRequest (wrong type, unknown field) fails only itself: its result is an invalid_request or malformed_json error.'
          # Any value is accepted, so the schema says so; PredictRequest first tells clients and generators what to send.
          items:
            anyOf:
              - { $ref: '#/components/schemas/PredictRequest' }
              - {}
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
      required: [id, observed_steps, mean]
      properties:
        id: { $ref: '#/components/schemas/AgentId' }
        observed_steps:
          type: integer
          minimum: 1
          maximum: 8
          description: 'observation steps within 0.2 s (half a step) of one of the pedestrian''s own observations: 8 for a 10 Hz or 2.5 Hz tracker, fewer at a lower rate or for a pedestrian who just appeared. A pedestrian is predicted when at least 2 steps are observed or interpolated, so this can be 1; steps before its track were extrapolated at constant velocity'
        mean: { $ref: '#/components/schemas/Trajectory' }
        samples:
          type: array
          description: 'num_samples trajectories; absent when output.samples is false'
          items: { $ref: '#/components/schemas/Trajectory' }
        modes:
          type: array
          description: 'with output.modes: at most that many, most probable first; fewer when the samples hold fewer distinct trajectories (one for a deterministic model)'
          items: { $ref: '#/components/schemas/Mode' }
          minItems: 1
          maxItems: 6
        gaussian:
          type: array
          description: 'with output.gaussian: one per future step'
          items: { $ref: '#/components/schemas/StepGaussian' }
          minItems: 12
          maxItems: 12
        worlds:
          type: array
          description: 'with output.worlds: the pedestrian''s trajectory in each of the forecast''s worlds, in their order'
          items: { $ref: '#/components/schemas/Trajectory' }
          minItems: 1
          maxItems: 6
        conflicts:
          type: array
          description: 'with output.conflicts: one per vehicle future, observed vehicles by id, then the plans of vehicles not observed, in request order'
          items: { $ref: '#/components/schemas/Conflict' }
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
        worlds:
          type: array
          description: 'with output.worlds: at most that many scene-level modes, most probable first (none when no pedestrian is predicted)'
          items: { $ref: '#/components/schemas/World' }
          maxItems: 6
        stochastic: { type: boolean, description: 'with output.gaussian: whether the model draws different samples at all (false: every covariance is zero)' }
        worlds_joint: { type: boolean, description: 'with output.worlds: whether the model is joint (its sample s of every pedestrian is one future of the scene). False: the pedestrians'' samples were drawn each on its own, so a world is no coherent scene; ask the joint default (GET /v1/models default_joint) for one' }
        alternatives:
          type: array
          description: 'with alternatives in the request: one forecast per path, in their order'
          items: { $ref: '#/components/schemas/AlternativeForecast' }
          maxItems: 8
        uses_plans: { type: boolean, description: 'with alternatives: whether the model reads plans. False: the alternatives'' forecasts are the same and only their conflicts differ; no reaction to a path is to be read into them' }
        routed_from: { type: string, description: 'where the request named no model and its scene was a crowd (more pedestrians than GET /v1/models `crowd.above_pedestrians`, or more than the default may take): the default it would have gone to; `model` is the crowd model that answered instead (docs/configuration.md, "Crowds"). Absent otherwise.' }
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
      required: [name, version, description, uses_vehicles, uses_social, stochastic, obs_len, pred_len, dt, trained_on, noise_dim, mode_temperature, mode_distance_weight, scene_noise_dim, joint, neighbours, vehicle_neighbours, uses_plans, batch_exact]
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
        use_for: { type: string, description: 'what to use the model for (models/MODELS.md, "Which model for what"); absent when the file does not say' }
        mode_temperature: { type: number, exclusiveMinimum: 0, description: 'T of its modes'' probabilities (output.modes), the softmax of ln(share) / T + w · ln(1 + d): share the samples'' share of the mode, d the distance (m) from its endpoint to that of the mode of the largest share; T and w fitted on DUT select (models/MODELS.md, "Modes"); T = 1 and w = 0 give the shares' }
        mode_distance_weight: { type: number, minimum: -10, maximum: 10, description: 'w of the modes'' probabilities (mode_temperature says how); 0 when the file sets none' }
        scene_noise_dim: { type: integer, minimum: 0, description: 'contract v1.1 (models/README.md): how many of the last components of each noise row are one draw per sample of the scene, the same for every pedestrian; 0 for a v1 file. The service draws them so; a V2 (tensor) client must too' }
        joint: { type: boolean, description: 'sample s of every pedestrian is one joint world of the scene, to be used together; false: each pedestrian''s samples are drawn on their own' }
        neighbours: { type: integer, minimum: 0, description: 'contract v1.2: how many nearest pedestrians each pedestrian''s interactions see; 0: all of them (a full-pair model). A scene costs a neighbourhood model N·k pairs, not N² (README, "Crowds")' }
        vehicle_neighbours: { type: integer, minimum: 0, description: 'contract v1.2: how many nearest vehicles each pedestrian''s interactions see; 0: all of them' }
        batch_exact: { type: boolean, description: 'a scene batched with others gets the bits it gets alone, on the grid of models/batching.json measured on this file and this ONNX Runtime; the server batches such models by default (README, "Batching")' }
        uses_plans: { type: boolean, description: 'contract v1.3: the model reads the vehicles'' plans (the request''s plans), so its forecast reacts to where a planned vehicle will go; false: the forecast is the same whatever the plans, which only the conflicts read' }
        checked_on_val:
          type: object
          additionalProperties: false
          required: [checked_on]
          description: 'what its calibrations were checked against on DUT val, for this file version (models/checks.json, written by the reports of models/MODELS.md "Conflicts" and "Ellipses"); absent: not checked'
          properties:
            checked_on: { type: string, description: 'dut val' }
            conflicts:
              type: object
              additionalProperties: false
              required: [cases, brier_skill, brier_skill_raw, auc]
              description: 'the conflict probabilities against what happened: Brier skill against always predicting the observed rate (above 0: better than it), calibrated and raw, and the AUC'
              properties:
                cases: { type: integer, minimum: 0 }
                brier_skill: { type: number }
                brier_skill_raw: { type: number }
                auc: { type: [number, 'null'] }
            ellipses:
              type: object
              additionalProperties: false
              required: [coverage_90, coverage_90_unscaled, worst_step]
              description: 'the share of true positions inside the 90% ellipses over the 12 steps, served and unscaled, and the served step furthest from 0.9'
              properties:
                coverage_90: { type: number }
                coverage_90_unscaled: { type: number }
                worst_step: { type: number }
        gaussian_scale:
          type: array
          items: { type: number, exclusiveMinimum: 0 }
          minItems: 12
          maxItems: 12
          description: 'each step''s variance scale of the gaussian answer (metadata pedcast.gaussian_scale, fitted on DUT select so that the 90% ellipses hold 90% there: models/MODELS.md, "Ellipses"); absent: the samples'' own covariance'
        conflict_calibration:
          type: object
          additionalProperties: false
          required: [method, fitted_on, cases, share, at_some_step, per_step]
          description: 'how its conflicts'' sample shares become probabilities (metadata pedcast.conflict_calibration): two maps, each a probability at each of the rising shares `share` (0 to 1), read on the straight lines between them; absent: the shares are the probabilities'
          properties:
            method: { type: string, enum: [isotonic, logistic] }
            fitted_on: { type: string, description: 'the data it was fitted on: dut select' }
            cases: { type: integer, minimum: 0, description: '(pedestrian, vehicle) cases it was fitted on' }
            share: { type: array, items: { type: number, minimum: 0, maximum: 1 }, minItems: 2 }
            at_some_step: { type: array, items: { type: number, minimum: 0, maximum: 1 }, minItems: 2, description: 'the map for probability' }
            per_step: { type: array, items: { type: number, minimum: 0, maximum: 1 }, minItems: 2, description: 'the map for per_step' }
    ModelList:
      type: object
      additionalProperties: false
      required: [default, models]
      properties:
        default: { type: string }
        default_joint: { type: string, description: 'the model a gRPC Session that names none is opened with: a joint one (joint: true), the one the rule of models/MODELS.md ("The default for joint use") picks where loaded, or --default-joint-model; absent when no joint model is loaded (such a session gets default)' }
        crowd:
          type: object
          additionalProperties: false
          required: [model, above_pedestrians]
          description: 'where scenes that name no model go when they have more than above_pedestrians pedestrians, or more than the default may take: a neighbourhood model (--crowd-model, by default the default''s neighbourhood variant) that answers with routed_from set; absent when nowhere (--crowd-above 0, or no such model loaded)'
          properties:
            model: { type: string }
            above_pedestrians: { type: integer, minimum: 1 }
        models:
          type: array
          items: { $ref: '#/components/schemas/ModelInfo' }
        last_reload:
          description: 'The outcome of the last reload of the models folder (SIGHUP, `POST /v1/admin/reload` or the folder watch); absent before the first. On failure the models listed are the ones from before it.'
          $ref: '#/components/schemas/ReloadStatus'
    ReloadStatus:
      type: object
      additionalProperties: false
      required: [ok, at, loaded, kept, removed]
      properties:
        ok: { type: boolean }
        at: { type: number, description: 'When it finished, Unix seconds.' }
        loaded: { type: array, items: { type: string }, description: 'New or changed files loaded, as name@version.' }
        kept: { type: integer, minimum: 0 }
        removed: { type: array, items: { type: string } }
        error: { type: string, description: 'Why it failed, naming the file.' }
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
              description: 'Stable; clients branch on it. session_protocol, invalid_scene_id, roster_mismatch, too_many_session_scenes, session_memory_exceeded, session_expired and session_idle come only from the gRPC Session RPC (its ErrorInfo reasons); they are listed so that the codes have one list.'
              enum:
                - malformed_json
                - invalid_request
                - session_protocol
                - invalid_scene_id
                - roster_mismatch
                - body_too_large
                - body_timeout
                - route_not_found
                - method_not_allowed
                - api_key_missing
                - api_key_unknown
                - unsupported_content_encoding
                - not_acceptable
                - unsupported_media_type
                - unknown_model
                - model_version_not_loaded
                - num_samples_out_of_range
                - no_frames
                - too_many_frames
                - too_many_agents
                - too_many_pedestrians
                - too_many_vehicles
                - too_many_scenes
                - too_many_session_scenes
                - session_memory_exceeded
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
                - invalid_output
                - invalid_plan
                - invalid_tensor
                - overloaded
                - shutting_down
                - inference_timeout
                - session_expired
                - session_idle
                - models_not_reloaded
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

openapi: 3.1.0
info:
  title: citymesh reconstruction service
  version: 0.1.0
  summary: Survey blocks in, georeferenced textured 3D city meshes out.
  description: |
    REST API of `citymesh-server` (see api/README.md for the contract in prose). Users upload a
    survey block (manifest + files, resumable), start a reconstruction job after OGC API -
    Processes, follow its progress and download the artifacts. Workers lease tasks through the
    `/v1/worker` endpoints.

    Conventions: JSON bodies are `application/json`; every error is
    `application/problem+json` (RFC 9457) with a stable `type`
    (`urn:citymesh:problem:<slug>`) and `field`, the JSON pointer or file path at fault.
    Lists are paged with `limit` (default 50, max 500) and `offset`.

    The request and response schemas of the block manifest, job request, job status, problem
    and report are the JSON Schema files in `api/schemas/` (draft-07), which the server itself
    validates against.
  license:
    name: Proprietary (citymesh project)
    identifier: LicenseRef-citymesh
  contact:
    name: citymesh maintainers
    url: https://citymesh.invalid/
servers:
  - url: http://127.0.0.1:8080
    description: a local citymesh-server (the port is in DATA_DIR/server.json)
security:
  - userToken: []
# Used by tools/validate-responses.mjs for requests that match no documented path (404) or no
# documented method of a path (405): the server answers them with problem+json too.
x-unmatched-responses:
  '404':
    $ref: '#/components/responses/ClientError'
  '405':
    $ref: '#/components/responses/ClientError'
tags:
  - name: datasets
    description: Survey blocks and their files (resumable uploads).
  - name: comparisons
    description: Accuracy of jobs with different platform subsets, side by side.
  - name: processes
    description: OGC API - Processes process list and description.
  - name: jobs
    description: Reconstruction jobs, their progress, events, logs and artifacts.
  - name: worker
    description: Task leases for citymesh-worker (worker tokens only).
  - name: operations
    description: Health and metrics.

paths:
  /v1/datasets:
    post:
      tags: [datasets]
      operationId: createDataset
      summary: Create a dataset from a block manifest
      description: |
        The body is the block manifest (`block.schema.json`). It is validated against the schema
        and cross-checked (unknown sensor, duplicate image, rotation, paths...); the manifest is
        stored as the dataset file `block.json`. The answer lists every file still to upload.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/Block'
      responses:
        '201':
          description: Dataset created; upload its files next.
          headers:
            Location:
              $ref: '#/components/headers/Location'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Dataset'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '413':
          $ref: '#/components/responses/TooLarge'
        '507':
          $ref: '#/components/responses/InsufficientStorage'
        '4XX':
          $ref: '#/components/responses/ClientError'
    get:
      tags: [datasets]
      operationId: listDatasets
      summary: List the tenant's datasets
      parameters:
        - $ref: '#/components/parameters/limit'
        - $ref: '#/components/parameters/offset'
      responses:
        '200':
          description: One page of datasets, newest first.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DatasetList'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/datasets/{datasetId}:
    parameters:
      - $ref: '#/components/parameters/datasetId'
    get:
      tags: [datasets]
      operationId: getDataset
      summary: One dataset with the upload state of every file
      responses:
        '200':
          description: The dataset.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Dataset'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '4XX':
          $ref: '#/components/responses/ClientError'
    delete:
      tags: [datasets]
      operationId: deleteDataset
      summary: Delete a dataset and its files
      responses:
        '204':
          description: Deleted.
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/datasets/{datasetId}/manifest:
    parameters:
      - $ref: '#/components/parameters/datasetId'
    get:
      tags: [datasets]
      operationId: getDatasetManifest
      summary: The dataset's block.json
      responses:
        '200':
          description: The manifest as stored.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Block'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/datasets/{datasetId}/files/{path}:
    parameters:
      - $ref: '#/components/parameters/datasetId'
      - $ref: '#/components/parameters/filePath'
    put:
      tags: [datasets]
      operationId: putDatasetFile
      summary: Upload a file of the dataset, whole or in chunks
      description: |
        Streams the body to disk. With `Content-Range: bytes START-END/TOTAL` the body is one
        chunk: a chunk starting beyond the stored offset answers 409 with `stored_bytes`; a
        chunk (partly) below it skips what is stored already (idempotent resend). When the file
        is complete its sha256 is checked against the manifest and `X-Content-SHA256`
        (mismatch: 422, the stored part is discarded). Re-sending a finished file is a no-op.
      parameters:
        - name: Content-Range
          in: header
          required: false
          description: '`bytes START-END/TOTAL` (END inclusive) for a chunk.'
          schema:
            type: string
            pattern: '^bytes [0-9]+-[0-9]+/([0-9]+|\*)$'
        - name: X-Content-SHA256
          in: header
          required: false
          description: Hex SHA-256 of the whole file; must agree with the manifest when both give one.
          schema:
            type: string
            pattern: '^[0-9a-fA-F]{64}$'
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema:
              type: string
              format: binary
      responses:
        '200':
          description: Chunk or file stored (or the file was already complete).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FileState'
        '201':
          description: Stored.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FileState'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'
        '413':
          $ref: '#/components/responses/TooLarge'
        '507':
          $ref: '#/components/responses/InsufficientStorage'
        '422':
          $ref: '#/components/responses/Unprocessable'
        '4XX':
          $ref: '#/components/responses/ClientError'
    get:
      tags: [datasets]
      operationId: getDatasetFileState
      summary: Upload state of one file as JSON
      responses:
        '200':
          description: The file's upload state (same headers as HEAD).
          headers:
            Upload-Offset:
              description: Bytes stored so far.
              schema:
                type: integer
                minimum: 0
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FileState'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '4XX':
          $ref: '#/components/responses/ClientError'
    head:
      tags: [datasets]
      operationId: headDatasetFile
      summary: How many bytes of the file are stored
      responses:
        '200':
          description: Upload state in headers; no body.
          headers:
            Upload-Offset:
              description: Bytes stored so far; resume the upload from here.
              schema:
                type: integer
                minimum: 0
            Upload-Length:
              description: The file's size when known (from the manifest or a Content-Range).
              schema:
                type: integer
                minimum: 0
            X-Upload-Complete:
              description: Whether the file is complete and verified.
              schema:
                type: string
                enum: ['true', 'false']
        '401':
          description: Missing or invalid token (no body for HEAD).
        '404':
          description: No such dataset or file (no body for HEAD).

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/datasets/{datasetId}/archive:
    parameters:
      - $ref: '#/components/parameters/datasetId'
    post:
      tags: [datasets]
      operationId: postDatasetArchive
      summary: Upload the block folder as one .tar, .tar.gz or .zip
      description: |
        Entries that are expected files of the manifest are stored; absolute paths, `..`,
        links and device files answer 400 naming the entry, and nothing of that archive is kept.
      requestBody:
        required: true
        content:
          application/x-tar:
            schema:
              type: string
              format: binary
          application/gzip:
            schema:
              type: string
              format: binary
          application/zip:
            schema:
              type: string
              format: binary
          application/octet-stream:
            schema:
              type: string
              format: binary
      responses:
        '200':
          description: |
            Files stored; the dataset with the new upload state, the paths stored and the regular
            files of the archive that the manifest does not expect. Entries may sit under one
            top-level folder (`myblock/images/...`).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ArchiveResult'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'
        '413':
          $ref: '#/components/responses/TooLarge'
        '507':
          $ref: '#/components/responses/InsufficientStorage'
        '422':
          $ref: '#/components/responses/Unprocessable'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/datasets/{datasetId}/commit:
    parameters:
      - $ref: '#/components/parameters/datasetId'
    post:
      tags: [datasets]
      operationId: commitDataset
      summary: Check completeness and mark the dataset ready
      responses:
        '200':
          description: Every file is stored and verified; status is `ready`.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Dataset'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/comparisons:
    post:
      tags: [comparisons]
      operationId: createComparison
      summary: Compare the accuracy of jobs run with different platform subsets
      description: |
        The paper's experiment as a feature (issue [G]): give 2–12 successful jobs of one block,
        typically run with job options `platforms` `["aerial"]`, `["aerial", "mms"]` and all
        three; the answer is a table region × platform combination of the cloud-to-mesh distance
        (from each job's report.json) with the trend per region, stored as a snapshot. The same
        figures as a page with plots: `/v1/comparisons/{comparisonId}/report.html`.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/ComparisonRequest'
      responses:
        '201':
          description: The comparison.
          headers:
            Location:
              $ref: '#/components/headers/Location'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Comparison'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'
        '422':
          $ref: '#/components/responses/NotComparable'
        '4XX':
          $ref: '#/components/responses/ClientError'
    get:
      tags: [comparisons]
      operationId: listComparisons
      summary: List the tenant's comparisons, newest first
      parameters:
        - $ref: '#/components/parameters/limit'
        - $ref: '#/components/parameters/offset'
      responses:
        '200':
          description: One page of comparisons.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ComparisonList'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/comparisons/{comparisonId}:
    parameters:
      - $ref: '#/components/parameters/comparisonId'
    get:
      tags: [comparisons]
      operationId: getComparison
      summary: One comparison
      responses:
        '200':
          description: The comparison as it was computed.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Comparison'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '4XX':
          $ref: '#/components/responses/ClientError'
    delete:
      tags: [comparisons]
      operationId: deleteComparison
      summary: Delete a comparison (the jobs stay)
      responses:
        '204':
          description: Deleted.
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/comparisons/{comparisonId}/report.html:
    parameters:
      - $ref: '#/components/parameters/comparisonId'
    get:
      tags: [comparisons]
      operationId: getComparisonPage
      summary: The comparison as a self-contained HTML page with plots
      responses:
        '200':
          description: HTML with inline CSS and SVG plots; no script, no external resource.
          content:
            text/html:
              schema:
                type: string
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '4XX':
          $ref: '#/components/responses/ClientError'
  /processes:
    get:
      tags: [processes]
      operationId: listProcesses
      summary: OGC API - Processes process list
      responses:
        '200':
          description: The processes this server runs.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ProcessList'
        '401':
          $ref: '#/components/responses/Unauthorized'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /processes/{processId}:
    parameters:
      - $ref: '#/components/parameters/processId'
    get:
      tags: [processes]
      operationId: describeProcess
      summary: OGC API - Processes process description
      responses:
        '200':
          description: The process, its inputs (dataset, options) and outputs.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ProcessDescription'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /processes/{processId}/execution:
    parameters:
      - $ref: '#/components/parameters/processId'
    post:
      tags: [processes, jobs]
      operationId: executeProcess
      summary: Start a reconstruction job
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/JobRequest'
      responses:
        '201':
          description: Job accepted.
          headers:
            Location:
              $ref: '#/components/headers/Location'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobStatus'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'
        '429':
          $ref: '#/components/responses/TooManyRequests'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /jobs:
    get:
      tags: [jobs]
      operationId: listJobs
      summary: List the tenant's jobs
      parameters:
        - $ref: '#/components/parameters/limit'
        - $ref: '#/components/parameters/offset'
        - name: status
          in: query
          required: false
          description: Only jobs with this status.
          schema:
            type: string
            enum: [accepted, running, successful, failed, dismissed]
      responses:
        '200':
          description: One page of job statuses, newest first.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobList'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /jobs/{jobId}:
    parameters:
      - $ref: '#/components/parameters/jobId'
    get:
      tags: [jobs]
      operationId: getJob
      summary: Job status with per-stage progress
      responses:
        '200':
          description: The job status.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobStatus'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '4XX':
          $ref: '#/components/responses/ClientError'
    delete:
      tags: [jobs]
      operationId: dismissJob
      summary: Cancel (dismiss) a job
      description: |
        A running job becomes `dismissed`; its workers are told on their next heartbeat. A job
        that already ended answers 200 with its status unchanged.
      responses:
        '200':
          description: The job status after dismissal.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobStatus'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /jobs/{jobId}/results:
    parameters:
      - $ref: '#/components/parameters/jobId'
    get:
      tags: [jobs]
      operationId: getJobResults
      summary: Links to every artifact of the job
      responses:
        '200':
          description: The artifacts produced so far.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Results'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /jobs/{jobId}/results/{file}:
    parameters:
      - $ref: '#/components/parameters/jobId'
      - name: file
        in: path
        required: true
        x-multi-segment: true
        description: |
          `tileset.json` and its tiles `<level>/<x>_<y>.glb` (the artifacts under `tiles/`, so
          the tileset's relative tile URIs resolve here too), or any other artifact by name:
          `model.glb`, `cmd.glb`, `report.html`, `sfm/images.txt`, ...
        schema:
          type: string
    get:
      tags: [jobs]
      operationId: getJobResultFile
      summary: A stable result URL for portals (3D Tiles, glb; Range, ETag, CORS)
      description: |
        What a CesiumJS or three.js page loads straight from the server, e.g.
        `/jobs/{jobId}/results/tileset.json`. Same bytes, headers and token rules as
        `/jobs/{jobId}/artifacts/{name}` (`Authorization: Bearer`, or `?access_token=` for
        clients that cannot send headers); a missing file answers 404 with CORS headers.
      parameters:
        - name: Range
          in: header
          required: false
          description: '`bytes=START-END`, one range.'
          schema:
            type: string
        - name: access_token
          in: query
          required: false
          description: The bearer token, for clients that cannot send headers.
          schema:
            type: string
      responses:
        '200':
          description: The file; media type by extension.
          headers:
            ETag:
              $ref: '#/components/headers/ETag'
            Access-Control-Allow-Origin:
              $ref: '#/components/headers/AccessControlAllowOrigin'
          content:
            application/json:
              schema:
                description: tileset.json (3D Tiles 1.1) and other JSON artifacts.
            model/gltf-binary:
              schema:
                type: string
                format: binary
            application/octet-stream:
              schema:
                type: string
                format: binary
        '206':
          description: The requested range.
          headers:
            Content-Range:
              description: '`bytes START-END/TOTAL`.'
              schema:
                type: string
          content:
            application/octet-stream:
              schema:
                type: string
                format: binary
        '304':
          description: Not modified (If-None-Match matched the ETag).
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '416':
          $ref: '#/components/responses/RangeNotSatisfiable'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /jobs/{jobId}/restart:
    parameters:
      - $ref: '#/components/parameters/jobId'
    post:
      tags: [jobs]
      operationId: restartJob
      summary: Re-run a stage and everything after it
      description: |
        Artifacts of the stages before `from` are reused; the job keeps its jobID and becomes
        `accepted`. 409 while the job is accepted/running or when an earlier stage did not
        succeed; 400 for a stage that is not in the job.
      parameters:
        - name: from
          in: query
          required: false
          description: Name of the first stage to re-run (api/pipeline.h); default the first stage.
          schema:
            type: string
            pattern: '^[a-z][a-z0-9_]*$'
      responses:
        '200':
          description: The job restarted in place.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobStatus'
        '201':
          description: The restarted job.
          headers:
            Location:
              $ref: '#/components/headers/Location'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobStatus'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /jobs/{jobId}/events:
    parameters:
      - $ref: '#/components/parameters/jobId'
    get:
      tags: [jobs]
      operationId: streamJobEvents
      summary: Server-Sent Events of the job's status and log
      description: |
        `event: status` with the job status JSON (`job_status.schema.json`) whenever it changes,
        `event: log` with one log line. The stream ends when the job has finished.
      responses:
        '200':
          description: An event stream.
          content:
            text/event-stream:
              schema:
                type: string
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /jobs/{jobId}/log:
    parameters:
      - $ref: '#/components/parameters/jobId'
    get:
      tags: [jobs]
      operationId: getJobLog
      summary: The job's log
      responses:
        '200':
          description: Log lines.
          content:
            text/plain:
              schema:
                type: string
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /jobs/{jobId}/artifacts/{name}:
    parameters:
      - $ref: '#/components/parameters/jobId'
      - $ref: '#/components/parameters/artifactName'
    get:
      tags: [jobs]
      operationId: getArtifact
      summary: An artifact's bytes (Range, ETag, CORS)
      security:
        - userToken: []
      parameters:
        - name: Range
          in: header
          required: false
          description: '`bytes=START-END`, one range.'
          schema:
            type: string
        - name: If-None-Match
          in: header
          required: false
          description: An ETag seen before; the same artifact answers 304.
          schema:
            type: string
        - name: access_token
          in: query
          required: false
          description: The bearer token, for clients that cannot send headers (viewers, EventSource).
          schema:
            type: string
      responses:
        '200':
          description: The artifact; media type by extension.
          headers:
            ETag:
              $ref: '#/components/headers/ETag'
            Access-Control-Allow-Origin:
              $ref: '#/components/headers/AccessControlAllowOrigin'
          content:
            model/gltf-binary:
              schema:
                type: string
                format: binary
            application/json:
              schema:
                description: JSON artifacts (report.json validates against report.schema.json).
            text/html:
              schema:
                type: string
            text/plain:
              schema:
                type: string
            application/octet-stream:
              schema:
                type: string
                format: binary
        '304':
          description: Not modified (If-None-Match matched the ETag).
          headers:
            ETag:
              $ref: '#/components/headers/ETag'
        '206':
          description: The requested range.
          headers:
            Content-Range:
              description: '`bytes START-END/TOTAL`.'
              schema:
                type: string
            ETag:
              $ref: '#/components/headers/ETag'
            Access-Control-Allow-Origin:
              $ref: '#/components/headers/AccessControlAllowOrigin'
          content:
            application/octet-stream:
              schema:
                type: string
                format: binary
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '416':
          $ref: '#/components/responses/RangeNotSatisfiable'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /:
    get:
      tags: [operations]
      operationId: getLandingPage
      summary: OGC API landing page (JSON), or the web console (HTML)
      description: |
        Content negotiation: `?f=json|html`, else an `Accept` naming `text/html` before
        `application/json` (a browser) gets the web console; everything else the landing page.
      security: []
      parameters:
        - name: f
          in: query
          required: false
          schema:
            type: string
            enum: [json, html]
      responses:
        '200':
          description: The landing page with its links (self, service-desc, conformance, processes, job-list).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/LandingPage'
            text/html:
              schema:
                type: string
        '503':
          description: HTML asked for, but the console is not built on this server.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '4XX':
          $ref: '#/components/responses/ClientError'
  /conformance:
    get:
      tags: [operations]
      operationId: getConformance
      summary: OGC API conformance classes (Processes core, JSON, OGC Process Description, job list, dismiss)
      security: []
      responses:
        '200':
          description: The classes implemented.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Conformance'
        '4XX':
          $ref: '#/components/responses/ClientError'
  /api:
    get:
      tags: [operations]
      operationId: getApiDefinition
      summary: This OpenAPI document (the landing page's service-desc)
      security: []
      responses:
        '200':
          description: api/openapi.yaml.
          content:
            application/vnd.oai.openapi;version=3.1:
              schema:
                type: string
        '503':
          description: The console bundle (which carries the document) is not built.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '4XX':
          $ref: '#/components/responses/ClientError'
  /console/{file}:
    parameters:
      - name: file
        in: path
        required: true
        x-multi-segment: true
        description: A file of the bundled web console (`app.js`, `style.css`, `draco/...`).
        schema:
          type: string
    get:
      tags: [operations]
      operationId: getConsoleFile
      summary: The web console's static files (bundled from server/web at build time)
      security: []
      responses:
        '200':
          description: The file; media type by extension.
          content:
            text/javascript:
              schema:
                type: string
            text/css:
              schema:
                type: string
            application/wasm:
              schema:
                type: string
                format: binary
        '304':
          description: Not modified (If-None-Match matched the ETag).
        '4XX':
          $ref: '#/components/responses/ClientError'
  /health:
    options:
      tags: [operations]
      operationId: corsPreflight
      summary: CORS preflight (any path answers OPTIONS the same way)
      security: []
      responses:
        '204':
          description: Allowed methods and headers for cross-origin portals.
          headers:
            Access-Control-Allow-Origin:
              $ref: '#/components/headers/AccessControlAllowOrigin'
            Access-Control-Allow-Methods:
              description: Methods allowed cross-origin.
              schema:
                type: string
            Access-Control-Allow-Headers:
              description: Request headers allowed cross-origin.
              schema:
                type: string
        '4XX':
          $ref: '#/components/responses/ClientError'
    get:
      tags: [operations]
      operationId: getHealth
      summary: Liveness (no token needed)
      security: []
      responses:
        '200':
          description: The server is up.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
        '4XX':
          $ref: '#/components/responses/ClientError'

  /metrics:
    get:
      tags: [operations]
      operationId: getMetrics
      summary: Prometheus metrics
      description: |
        `citymesh_http_requests_total{method,code}`, `citymesh_http_request_seconds` (histogram),
        `citymesh_queue_depth`, `citymesh_leases_active`, `citymesh_tasks_outstanding` (their sum,
        the worker autoscaler's metric), `citymesh_jobs{status}`,
        `citymesh_upload_rehashed_bytes_total` (bytes read back from disk to hash a file at its
        completion: its hash was not kept across its chunks, e.g. after a restart).
      security: []
      responses:
        '200':
          description: Prometheus text exposition format.
          content:
            text/plain:
              schema:
                type: string
        '4XX':
          $ref: '#/components/responses/ClientError'

  /v1/worker/lease:
    post:
      tags: [worker]
      operationId: leaseTask
      summary: Lease the next queued task
      security:
        - workerToken: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/LeaseRequest'
      responses:
        '200':
          description: A task, leased until `lease_expires`.
          content:
            application/json:
              schema:
                type: object
                required: [task]
                properties:
                  task:
                    $ref: '#/components/schemas/Task'
        '204':
          description: Nothing is queued; ask again later.
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/worker/tasks/{taskId}/heartbeat:
    parameters:
      - $ref: '#/components/parameters/taskId'
    post:
      tags: [worker]
      operationId: heartbeatTask
      summary: Extend the lease, report progress and log lines
      security:
        - workerToken: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/HeartbeatRequest'
      responses:
        '200':
          description: Lease extended; `cancel` tells the worker to kill the stage.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HeartbeatResponse'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/worker/tasks/{taskId}/inputs/{name}:
    parameters:
      - $ref: '#/components/parameters/taskId'
      - $ref: '#/components/parameters/artifactName'
      - $ref: '#/components/parameters/leaseIdHeader'
    get:
      tags: [worker]
      operationId: getTaskInput
      summary: An input's bytes
      security:
        - workerToken: []
      responses:
        '200':
          description: The input (`dataset/<path>` or `artifacts/<name>`).
          content:
            application/octet-stream:
              schema:
                type: string
                format: binary
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/worker/tasks/{taskId}/outputs/{name}:
    parameters:
      - $ref: '#/components/parameters/taskId'
      - $ref: '#/components/parameters/artifactName'
      - $ref: '#/components/parameters/leaseIdHeader'
    put:
      tags: [worker]
      operationId: putTaskOutput
      summary: Upload an output file of the task
      security:
        - workerToken: []
      parameters:
        - name: X-Content-SHA256
          in: header
          required: true
          description: Hex SHA-256 of the body; checked on arrival.
          schema:
            type: string
            pattern: '^[0-9a-fA-F]{64}$'
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema:
              type: string
              format: binary
      responses:
        '201':
          description: Stored.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/OutputFile'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'
        '413':
          $ref: '#/components/responses/TooLarge'
        '507':
          $ref: '#/components/responses/InsufficientStorage'
        '422':
          $ref: '#/components/responses/Unprocessable'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/worker/tasks/{taskId}/placed:
    parameters:
      - $ref: '#/components/parameters/taskId'
    post:
      tags: [worker]
      operationId: placeTaskOutput
      summary: Record an output the worker wrote into the shared data directory
      description: |
        Shared storage (a worker started with `--shared-data` mounts the server's data directory):
        instead of uploading an output, the worker writes it as `file` into the lease's
        `placed_dir` (Task) and posts this. The server hashes the file itself, compares with the
        given sha256 and size (422 and the file removed when they differ), moves it to its staging
        name and records it exactly as an upload; `complete` then lists it as usual.
      security:
        - workerToken: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/PlacedRequest'
      responses:
        '200':
          description: Recorded as an output of this lease.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/OutputFile'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'
        '422':
          $ref: '#/components/responses/Unprocessable'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/worker/tasks/{taskId}/complete:
    parameters:
      - $ref: '#/components/parameters/taskId'
    post:
      tags: [worker]
      operationId: completeTask
      summary: Finish the task successfully
      description: |
        Every listed output must have been uploaded under this lease with that sha256 and size
        (otherwise 422 naming `/outputs/i`). A repeated complete for the same lease (the first
        answer was lost) answers 200 again.
      security:
        - workerToken: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CompleteRequest'
      responses:
        '200':
          description: Recorded.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Ok'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'
        '422':
          $ref: '#/components/responses/Unprocessable'

        '4XX':
          $ref: '#/components/responses/ClientError'
  /v1/worker/tasks/{taskId}/fail:
    parameters:
      - $ref: '#/components/parameters/taskId'
    post:
      tags: [worker]
      operationId: failTask
      summary: Report that the task failed
      security:
        - workerToken: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/FailRequest'
      responses:
        '200':
          description: Recorded; the task is retried or the job fails.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Ok'
        '400':
          $ref: '#/components/responses/BadRequest'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/Conflict'

        '4XX':
          $ref: '#/components/responses/ClientError'
components:
  securitySchemes:
    userToken:
      type: http
      scheme: bearer
      description: |
        User token `cmu_...` of one tenant (`citymesh-server token create`). Another tenant's ids
        answer 404. Tokens are stored as SHA-256 hashes.
    workerToken:
      type: http
      scheme: bearer
      description: Worker token `cmw_...`; reaches only `/v1/worker/...`.

  parameters:
    datasetId:
      name: datasetId
      in: path
      required: true
      description: Dataset id.
      schema:
        type: string
    jobId:
      name: jobId
      in: path
      required: true
      description: Job id.
      schema:
        type: string
    comparisonId:
      name: comparisonId
      in: path
      required: true
      description: Comparison id.
      schema:
        type: string
    taskId:
      name: taskId
      in: path
      required: true
      description: Task id.
      schema:
        type: string
    processId:
      name: processId
      in: path
      required: true
      description: Process id; this server runs `reconstruct`.
      schema:
        type: string
        enum: [reconstruct]
    filePath:
      name: path
      in: path
      required: true
      x-multi-segment: true
      description: |
        File path from the manifest, e.g. `images/uav/0001.jpg`. It spans several path
        segments; each segment may be percent-encoded.
      schema:
        type: string
    artifactName:
      name: name
      in: path
      required: true
      x-multi-segment: true
      description: |
        Artifact or input name, e.g. `sfm/cameras.txt` or `dataset/images/uav/0001.jpg`; spans
        several path segments.
      schema:
        type: string
    leaseIdHeader:
      name: X-Lease-Id
      in: header
      required: true
      description: The lease id of the task (from the lease answer).
      schema:
        type: string
    limit:
      name: limit
      in: query
      required: false
      description: Page size.
      schema:
        type: integer
        minimum: 1
        maximum: 500
        default: 50
    offset:
      name: offset
      in: query
      required: false
      description: Items to skip.
      schema:
        type: integer
        minimum: 0
        default: 0

  headers:
    Location:
      description: URL path of the created resource.
      schema:
        type: string
    ETag:
      description: Quoted hex SHA-256 of the artifact.
      schema:
        type: string
    AccessControlAllowOrigin:
      description: '`*`: portals on other origins may load artifacts.'
      schema:
        type: string

  responses:
    ClientError:
      description: |
        Any other client error (wrong token kind, oversize body, method not allowed...), always
        problem+json.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    BadRequest:
      description: Malformed or invalid input; `field` names the JSON pointer or file at fault.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Unauthorized:
      description: Missing or invalid bearer token.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Forbidden:
      description: The token is of the wrong kind for this endpoint.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    NotFound:
      description: No such resource for this tenant.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Conflict:
      description: |
        Conflicts with the current state (chunk beyond the stored offset with `stored_bytes`,
        incomplete dataset with `missing`, lease no longer held, dataset in use...).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    TooLarge:
      description: The body or file exceeds the server's limit.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    TooManyRequests:
      description: The tenant already has as many jobs accepted or running as its quota allows.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    InsufficientStorage:
      description: >-
        The server's disk is full. Nothing acknowledged before is lost; for a file upload the
        bytes stored so far stay (HEAD tells how many), so the upload resumes once space is freed.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    RangeNotSatisfiable:
      description: The Range header does not fit the artifact.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    NotComparable:
      description: The jobs' reports cannot be compared (another block, no reference cloud); `field` names the job (`/jobs/N`).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Unprocessable:
      description: Content fails verification (sha256 mismatch, size mismatch).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'

  schemas:
    Block:
      $ref: './schemas/block.schema.json'
    JobRequest:
      $ref: './schemas/job_request.schema.json'
    JobStatus:
      $ref: './schemas/job_status.schema.json'
    Problem:
      $ref: './schemas/problem.schema.json'
    Report:
      $ref: './schemas/report.schema.json'
    Comparison:
      $ref: './schemas/comparison.schema.json'
    ComparisonRequest:
      type: object
      required: [jobs]
      additionalProperties: false
      properties:
        jobs:
          type: array
          minItems: 2
          maxItems: 12
          uniqueItems: true
          items:
            type: string
            minLength: 1
          description: Job ids in the order of the table's columns (fewest platforms first reads best).
    ComparisonList:
      type: object
      required: [items, total, limit, offset, links]
      properties:
        items:
          type: array
          items:
            type: object
            required: [id, links]
            properties:
              id:
                type: string
              created:
                type: string
              block:
                type: string
              jobs:
                type: array
                items:
                  type: string
              labels:
                type: array
                items:
                  type: string
              links:
                type: array
                items:
                  $ref: '#/components/schemas/Link'
        total:
          type: integer
          minimum: 0
        limit:
          type: integer
          minimum: 1
          maximum: 500
        offset:
          type: integer
          minimum: 0
        links:
          type: array
          items:
            $ref: '#/components/schemas/Link'

    Link:
      type: object
      required: [href, rel]
      properties:
        href:
          type: string
        rel:
          type: string
        type:
          type: string
        title:
          type: string

    Sha256OrNull:
      oneOf:
        - type: string
          pattern: '^[0-9a-f]{64}$'
        - type: 'null'

    FileState:
      type: object
      description: Upload state of one dataset file.
      required: [path, stored_bytes, complete]
      properties:
        path:
          type: string
        sha256:
          $ref: '#/components/schemas/Sha256OrNull'
        stored_bytes:
          type: integer
          minimum: 0
        size:
          type: [integer, 'null']
          minimum: 0
        complete:
          type: boolean

    Dataset:
      type: object
      required: [id, name, status, links]
      properties:
        id:
          type: string
        name:
          type: string
        status:
          type: string
          enum: [uploading, ready]
        created:
          type: string
          format: date-time
        updated:
          type: string
          format: date-time
        files:
          type: array
          items:
            $ref: '#/components/schemas/FileState'
        files_total:
          type: integer
          minimum: 0
        files_complete:
          type: integer
          minimum: 0
        stored_bytes:
          type: integer
          minimum: 0
        links:
          type: array
          items:
            $ref: '#/components/schemas/Link'

    ArchiveResult:
      allOf:
        - $ref: '#/components/schemas/Dataset'
        - type: object
          required: [stored, ignored_entries]
          properties:
            stored:
              type: array
              items:
                type: string
            ignored_entries:
              type: array
              items:
                type: string

    DatasetList:
      type: object
      required: [items, total, limit, offset, links]
      properties:
        items:
          type: array
          items:
            $ref: '#/components/schemas/Dataset'
        total:
          type: integer
          minimum: 0
        limit:
          type: integer
          minimum: 1
          maximum: 500
        offset:
          type: integer
          minimum: 0
        links:
          type: array
          items:
            $ref: '#/components/schemas/Link'

    JobList:
      type: object
      required: [items, total, limit, offset, links]
      properties:
        items:
          type: array
          items:
            $ref: '#/components/schemas/JobStatus'
        jobs:
          type: array
          description: The same items under the OGC API - Processes name.
          items:
            $ref: '#/components/schemas/JobStatus'
        total:
          type: integer
          minimum: 0
        limit:
          type: integer
          minimum: 1
          maximum: 500
        offset:
          type: integer
          minimum: 0
        links:
          type: array
          items:
            $ref: '#/components/schemas/Link'

    Artifact:
      type: object
      required: [name, href, type, size, sha256]
      properties:
        name:
          type: string
          description: Result layout name (DESIGN.md section 4), e.g. `model.glb`.
        href:
          type: string
        type:
          type: string
          description: Media type.
        size:
          type: integer
          minimum: 0
        sha256:
          type: string
          pattern: '^[0-9a-f]{64}$'
        stage:
          type: string

    Results:
      type: object
      required: [artifacts]
      properties:
        artifacts:
          type: array
          items:
            $ref: '#/components/schemas/Artifact'

    ProcessSummary:
      type: object
      required: [id, version]
      properties:
        id:
          type: string
        title:
          type: string
        description:
          type: string
        version:
          type: string
        jobControlOptions:
          type: array
          items:
            type: string
        outputTransmission:
          type: array
          items:
            type: string
        links:
          type: array
          items:
            $ref: '#/components/schemas/Link'

    ProcessList:
      type: object
      required: [processes]
      properties:
        processes:
          type: array
          items:
            $ref: '#/components/schemas/ProcessSummary'
        links:
          type: array
          items:
            $ref: '#/components/schemas/Link'

    ProcessDescription:
      allOf:
        - $ref: '#/components/schemas/ProcessSummary'
        - type: object
          properties:
            inputs:
              type: object
              description: OGC input descriptions (dataset, options).
            outputs:
              type: object
              description: OGC output descriptions (the result layout).
            stages:
              type: array
              description: The stages a job runs (api/pipeline.h).
              items:
                type: object

    LandingPage:
      type: object
      required: [links]
      properties:
        title:
          type: string
        description:
          type: string
        links:
          type: array
          items:
            type: object
            required: [href, rel]
            properties:
              href:
                type: string
              rel:
                type: string
              type:
                type: string
              title:
                type: string
    Conformance:
      type: object
      required: [conformsTo]
      properties:
        conformsTo:
          type: array
          items:
            type: string
    Health:
      type: object
      required: [status]
      properties:
        status:
          type: string
          const: ok
        version:
          type: string

    LeaseRequest:
      type: object
      required: [worker]
      properties:
        worker:
          type: string
          description: '`host:pid` of the worker.'
        slots:
          type: integer
          minimum: 1
        memory_bytes:
          type: integer
          minimum: 0
        stages:
          type: array
          description: Stages this worker can run (default all it knows).
          items:
            type: string

    TaskInput:
      type: object
      required: [name, href, sha256, size]
      properties:
        name:
          type: string
          description: '`dataset/<path>` or `artifacts/<name>`.'
        href:
          type: string
        sha256:
          $ref: '#/components/schemas/Sha256OrNull'
        size:
          type: [integer, 'null']
          minimum: 0
        path:
          type: string
          description: |
            Where the input is stored, relative to the server's data directory: a worker that
            mounts it (`--shared-data`) reads it there instead of downloading `href`.

    Task:
      type: object
      required: [id, job_id, stage, index, count, attempt, lease_id, lease_expires,
                 heartbeat_interval_s, options, inputs]
      properties:
        id:
          type: string
        job_id:
          type: string
        stage:
          type: string
        index:
          type: integer
          minimum: 0
        count:
          type: integer
          minimum: 1
        attempt:
          type: integer
          minimum: 1
        lease_id:
          type: string
        lease_expires:
          type: string
          format: date-time
        heartbeat_interval_s:
          type: number
          exclusiveMinimum: 0
        options:
          type: object
          description: The job's options (job_request.schema.json `options`).
        inputs:
          type: array
          items:
            $ref: '#/components/schemas/TaskInput'
        placed_dir:
          type: string
          description: |
            Relative to the server's data directory: the folder where a worker that mounts it
            writes this lease's outputs before `POST .../placed`.

    HeartbeatRequest:
      type: object
      required: [lease_id]
      properties:
        lease_id:
          type: string
        progress:
          type: number
          minimum: 0
          maximum: 1
        message:
          type: string
        log:
          type: array
          items:
            type: string

    HeartbeatResponse:
      type: object
      required: [cancel]
      properties:
        cancel:
          type: boolean
        lease_expires:
          type: [string, 'null']
          format: date-time

    OutputFile:
      type: object
      required: [name, sha256, size]
      properties:
        name:
          type: string
        sha256:
          type: string
          pattern: '^[0-9a-f]{64}$'
        size:
          type: integer
          minimum: 0

    PlacedRequest:
      type: object
      required: [lease_id, name, file]
      properties:
        lease_id:
          type: string
        name:
          type: string
          description: The output's artifact name, as for an upload.
        file:
          type: string
          description: A plain file name inside the lease's `placed_dir`.
        sha256:
          type: string
          pattern: '^[0-9a-fA-F]{64}$'
        size:
          type: integer
          minimum: 0

    CompleteRequest:
      type: object
      required: [lease_id, outputs]
      properties:
        lease_id:
          type: string
        summary:
          type: object
          description: The stage's summary.json.
        outputs:
          type: array
          items:
            $ref: '#/components/schemas/OutputFile'

    FailRequest:
      type: object
      required: [lease_id, message]
      properties:
        lease_id:
          type: string
        message:
          type: string
        retryable:
          type: boolean

    Ok:
      type: object
      properties:
        ok:
          type: boolean

openapi: 3.1.0
info:
  title: reward-service
  description: 'COPL focal rewards from a vision-language backend (GET /v1/model names it, its grid, embed_dim
    and input_size): per-frame confidence maps of a target object and a Gaussian-centred reward, plus
    the MineCLIP video reward baseline where the backend has one. Responses say whether the weights are
    official, unverified or synthetic (untrained).'
  version: 0.1.0
paths:
  /v1/rewards:
    post:
      tags:
      - rewards
      summary: Focal rewards and confidence maps for a batch of frames
      operationId: rewards
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/RewardsRequest'
          application/msgpack:
            schema:
              type: string
              format: binary
              description: 'msgpack map with the same fields as the JSON form; frames as {"data": <N*H*W*3
                raw RGB bytes>, "shape": [N, H, W, 3]} or a list of {"raw": <bytes>, "shape": [H, W, 3]}
                / {"png": <bytes>} / {"jpeg": <bytes>}. With Accept: application/msgpack the response
                carries rewards/maps/embeddings as little-endian float32 byte blocks with their shapes;
                top_words as a list, per frame, of {"words": [...], "indices": <uint16 block [rows, cols,
                k]>, "probs": <float32 block [rows, cols, k]>}.'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RewardsResponse'
        '408':
          description: the request body did not arrive in time (connection closed)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '413':
          description: payload too large (frames, pixels or bytes over a limit)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '415':
          description: unsupported Content-Type
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '422':
          description: invalid input; the message names the problem
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '429':
          description: this client's budget of new text encodings is spent (Retry-After set)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '503':
          description: overloaded (Retry-After set) or not ready
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
  /v1/embeddings:
    post:
      tags:
      - rewards
      summary: CLS image embeddings of a batch of frames (input of the MineCLIP video reward)
      operationId: embeddings
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/EmbeddingsRequest'
          application/msgpack:
            schema:
              type: string
              format: binary
              description: 'msgpack map {"frames": ...}, frames as in /v1/rewards: {"data": <N*H*W*3 raw
                RGB bytes>, "shape": [N, H, W, 3]} or a list of {"raw": <bytes>, "shape": [H, W, 3]} /
                {"png": <bytes>} / {"jpeg": <bytes>}. With Accept: application/msgpack the embeddings
                come as one little-endian float32 block with its shape [N, E].'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/EmbeddingsResponse'
        '408':
          description: the request body did not arrive in time (connection closed)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '413':
          description: payload too large (frames, pixels or bytes over a limit)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '415':
          description: unsupported Content-Type
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '422':
          description: invalid input; the message names the problem
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '429':
          description: this client's budget of new text encodings is spent (Retry-After set)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '503':
          description: overloaded (Retry-After set) or not ready
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
  /v1/targets:
    post:
      tags:
      - targets
      summary: Resolve an instruction to the object a focal reward should centre
      operationId: targets
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/TargetsRequest'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TargetsResponse'
        '408':
          description: the request body did not arrive in time (connection closed)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '413':
          description: payload too large (frames, pixels or bytes over a limit)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '415':
          description: unsupported Content-Type
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '422':
          description: invalid input; the message names the problem
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '429':
          description: this client's budget of new text encodings is spent (Retry-After set)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '503':
          description: overloaded (Retry-After set) or not ready
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
  /v1/mineclip-rewards:
    post:
      tags:
      - rewards
      summary: MineCLIP video reward (COPL's baseline) from windows of frame embeddings
      operationId: mineclip_rewards
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/MineclipRewardsRequest'
          application/msgpack:
            schema:
              type: string
              format: binary
              description: 'msgpack map: {"embeddings": {"data": <B*T*E little-endian float32 bytes>,
                "shape": [B, T, E]}, "prompt": str, "negative_prompts": [str] | null}'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MineclipRewardsResponse'
        '408':
          description: the request body did not arrive in time (connection closed)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '413':
          description: payload too large (frames, pixels or bytes over a limit)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '415':
          description: unsupported Content-Type
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '422':
          description: invalid input; the message names the problem
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '429':
          description: this client's budget of new text encodings is spent (Retry-After set)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '503':
          description: overloaded (Retry-After set) or not ready
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
  /v1/model:
    get:
      tags:
      - model
      summary: The loaded model, its weights (official, unverified or synthetic) and settings
      operationId: model
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelInfoResponse'
  /v1/visualize:
    post:
      tags:
      - rewards
      summary: The frame with its confidence map overlaid and the reward written on it (PNG)
      operationId: visualize
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/VisualizeRequest'
        required: true
      responses:
        '200':
          description: overlay image, 2x the model's view of the frame (input_size of /v1/model)
          headers:
            X-Reward-Warnings:
              description: 'set when the frame''s aspect ratio differs from the model input''s (it was
                stretched): the warning /v1/rewards puts in `warnings`'
              schema:
                type: string
          content:
            image/png: {}
        '408':
          description: the request body did not arrive in time (connection closed)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '413':
          description: payload too large (frames, pixels or bytes over a limit)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '415':
          description: unsupported Content-Type
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '422':
          description: invalid input; the message names the problem
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '429':
          description: this client's budget of new text encodings is spent (Retry-After set)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '503':
          description: overloaded (Retry-After set) or not ready
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
  /healthz:
    get:
      tags:
      - health
      summary: Health
      operationId: health
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HealthResponse'
  /readyz:
    get:
      tags:
      - health
      summary: Ready
      operationId: ready
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HealthResponse'
        '503':
          description: loading, warming up or draining
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
  /metrics:
    get:
      tags:
      - health
      summary: Metrics
      operationId: metrics
      responses:
        '200':
          description: Prometheus text format
          content:
            text/plain: {}
components:
  schemas:
    EmbeddingsResponse:
      properties:
        embeddings:
          items:
            items:
              type: number
            type: array
          type: array
          title: Embeddings
          description: '[N][E] CLS image embeddings, in frame order (the video reward''s input)'
        model:
          $ref: '#/components/schemas/ModelStamp'
        warning:
          anyOf:
          - type: string
          - type: 'null'
          title: Warning
          description: set when the weights are synthetic
        warnings:
          items:
            type: string
          type: array
          title: Warnings
          description: about the frames, e.g. those whose aspect ratio the resize to the model input changes
            (naming the frame indices and sizes); empty when there is nothing to say
        timings_ms:
          additionalProperties:
            type: number
          type: object
          title: Timings Ms
      type: object
      required:
      - embeddings
      - model
      - timings_ms
      title: EmbeddingsResponse
    ErrorBody:
      properties:
        code:
          type: string
          title: Code
        message:
          type: string
          title: Message
        details:
          additionalProperties: true
          type: object
          title: Details
        request_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Request Id
      type: object
      required:
      - code
      - message
      title: ErrorBody
    ErrorResponse:
      properties:
        error:
          $ref: '#/components/schemas/ErrorBody'
      required:
      - error
      title: ErrorResponse
      type: object
    HealthResponse:
      properties:
        status:
          type: string
          title: Status
      type: object
      required:
      - status
      title: HealthResponse
    MineclipRewardsResponse:
      properties:
        rewards:
          items:
            type: number
          type: array
          title: Rewards
        model:
          $ref: '#/components/schemas/ModelStamp'
        warning:
          anyOf:
          - type: string
          - type: 'null'
          title: Warning
      type: object
      required:
      - rewards
      - model
      title: MineclipRewardsResponse
    ModelInfoResponse:
      properties:
        name:
          type: string
          title: Name
        backend:
          type: string
          title: Backend
          description: 'the --backend kind: mineclip or openclip'
          examples:
          - openclip
        architecture:
          type: string
          title: Architecture
          description: the model within that kind (mineclip-attn...)
          examples:
          - ViT-B-16
        fingerprint:
          type: string
          title: Fingerprint
        weights:
          type: string
          enum:
          - official
          - unverified
          - synthetic
          title: Weights
        synthetic:
          type: boolean
          title: Synthetic
        warning:
          anyOf:
          - type: string
          - type: 'null'
          title: Warning
        source:
          type: string
          title: Source
        grid:
          items:
            type: integer
          type: array
          title: Grid
          examples:
          - - 10
            - 16
        embed_dim:
          type: integer
          title: Embed Dim
        vocabulary_size:
          type: integer
          title: Vocabulary Size
        templates:
          type: integer
          title: Templates
          description: prompt templates in each word's text ensemble
        device:
          type: string
          title: Device
        dtype:
          type: string
          title: Dtype
        ready:
          type: boolean
          title: Ready
        pad_embedding:
          anyOf:
          - items:
              type: number
            type: array
          - type: 'null'
          title: Pad Embedding
          description: CLS of an all-black frame (COPL pads short video windows with it)
        input_size:
          anyOf:
          - items:
              type: integer
            type: array
          - type: 'null'
          title: Input Size
          description: '[H, W] the model sees: every frame is resized to it (send frames this size; larger
            ones only cost bandwidth)'
          examples:
          - - 160
            - 256
        limits:
          anyOf:
          - $ref: '#/components/schemas/RequestLimitsModel'
          - type: 'null'
          description: per-request bounds
      type: object
      required:
      - name
      - backend
      - architecture
      - fingerprint
      - weights
      - synthetic
      - warning
      - source
      - grid
      - embed_dim
      - vocabulary_size
      - templates
      - device
      - dtype
      - ready
      title: ModelInfoResponse
    ModelStamp:
      properties:
        name:
          type: string
          title: Name
        fingerprint:
          type: string
          title: Fingerprint
        weights:
          type: string
          enum:
          - official
          - unverified
          - synthetic
          title: Weights
        synthetic:
          type: boolean
          title: Synthetic
      type: object
      required:
      - name
      - fingerprint
      - weights
      - synthetic
      title: ModelStamp
      description: Which weights produced a response; ``synthetic`` true = untrained, not a real reward.
    RequestLimitsModel:
      properties:
        max_body_bytes:
          type: integer
          title: Max Body Bytes
          description: largest request body (413 beyond it)
        max_frames_per_request:
          type: integer
          title: Max Frames Per Request
        max_image_pixels:
          type: integer
          title: Max Image Pixels
          description: largest frame, H×W
        max_request_pixels:
          type: integer
          title: Max Request Pixels
          description: all of one request's frames, H×W summed
        max_new_words_per_request:
          type: integer
          title: Max New Words Per Request
          description: words one request may add to the text cache
        max_new_prompts_per_request:
          type: integer
          title: Max New Prompts Per Request
          description: video-reward prompts one request may add to the text cache
      type: object
      required:
      - max_body_bytes
      - max_frames_per_request
      - max_image_pixels
      - max_request_pixels
      - max_new_words_per_request
      - max_new_prompts_per_request
      title: RequestLimitsModel
      description: The per-request bounds this service enforces (a client splits its calls to fit them).
    RewardResultModel:
      properties:
        reward:
          type: number
          title: Reward
          description: focal reward of the frame
        target:
          type: string
          title: Target
          description: the object the map is about
        map:
          anyOf:
          - items:
              items:
                type: number
              type: array
            type: array
          - type: 'null'
          title: Map
          description: target probabilities, [rows][cols] (the grid of /v1/model)
        embedding:
          anyOf:
          - items:
              type: number
            type: array
          - type: 'null'
          title: Embedding
          description: CLS image embedding, [embed_dim] (of /v1/model)
        top_words:
          anyOf:
          - $ref: '#/components/schemas/TopWordsModel'
          - type: 'null'
          description: each patch's most likely words (only with options.top_words > 0)
      type: object
      required:
      - reward
      - target
      title: RewardResultModel
    RewardsResponse:
      properties:
        results:
          items:
            $ref: '#/components/schemas/RewardResultModel'
          type: array
          title: Results
        model:
          $ref: '#/components/schemas/ModelStamp'
        warning:
          anyOf:
          - type: string
          - type: 'null'
          title: Warning
          description: set when the weights are synthetic
        warnings:
          items:
            type: string
          type: array
          title: Warnings
          description: about the frames, e.g. those whose aspect ratio the resize to the model input changes
            (naming the frame indices and sizes); empty when there is nothing to say
        timings_ms:
          additionalProperties:
            type: number
          type: object
          title: Timings Ms
      type: object
      required:
      - results
      - model
      - timings_ms
      title: RewardsResponse
    TargetsResponse:
      properties:
        target:
          anyOf:
          - type: string
          - type: 'null'
          title: Target
        object_centric:
          type: boolean
          title: Object Centric
        source:
          type: string
          enum:
          - explicit
          - rules
          - llm
          title: Source
        resolver:
          type: string
          enum:
          - explicit
          - rules-minecraft
          - rules-general
          - llm
          title: Resolver
          description: 'which resolver answered: rules-<domain> (the backend''s domain: minecraft for
            mineclip, general for openclip), llm, or explicit'
      type: object
      required:
      - target
      - object_centric
      - source
      - resolver
      title: TargetsResponse
    TopWordsModel:
      properties:
        words:
          items:
            type: string
          type: array
          title: Words
          description: the words that rank in some patch's top k, in vocabulary order
        indices:
          items:
            items:
              items:
                type: integer
              type: array
            type: array
          type: array
          title: Indices
          description: '[rows][cols][k] positions in words, most likely first'
        probs:
          items:
            items:
              items:
                type: number
              type: array
            type: array
          type: array
          title: Probs
          description: '[rows][cols][k] their probabilities, descending'
      type: object
      required:
      - words
      - indices
      - probs
      title: TopWordsModel
      description: A frame's most likely words per patch (``options.top_words`` = k).
    FrameModel:
      additionalProperties: false
      description: 'One frame: exactly one of ``png``, ``jpeg`` (base64 files) or ``raw`` (base64 RGB
        bytes).'
      properties:
        png:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          description: base64 PNG file (RGB or gray), or a data URI data:image/png;base64,...
          title: Png
        jpeg:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          description: base64 JPEG file, or a data URI data:image/jpeg;base64,...
          title: Jpeg
        raw:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          description: base64 of H×W×3 uint8 RGB bytes, row-major
          title: Raw
        shape:
          anyOf:
          - items:
              type: integer
            maxItems: 4
            type: array
          - type: 'null'
          default: null
          description: '[H, W, 3] for raw frames'
          examples:
          - - 160
            - 256
            - 3
          title: Shape
      title: FrameModel
      type: object
    RewardOptionsModel:
      additionalProperties: false
      description: How confidence maps become rewards (COPL's ``--ir_*`` flags) and what to return.
      properties:
        kernel:
          default: gaussian
          description: focal kernel; gaussian σ=(W/3,H/3) is COPL's default
          enum:
          - gaussian
          - gaussian_thin
          - linear
          - none
          title: Kernel
          type: string
        argmax_mask:
          default: false
          description: count only patches where the target wins
          title: Argmax Mask
          type: boolean
        binarize:
          anyOf:
          - exclusiveMaximum: 1.0
            minimum: 0.0
            type: number
          - type: 'null'
          default: null
          description: 'threshold: above → 1, below → 0 (COPL hunt: 0.2 with argmax_mask)'
          title: Binarize
        denoise:
          anyOf:
          - maximum: 1.0
            minimum: 0.0
            type: number
          - type: 'null'
          default: null
          description: prompt-denoising threshold (COPL default 0.5); null = off
          title: Denoise
        vocabulary:
          anyOf:
          - items:
              type: string
            maxItems: 512
            type: array
          - type: 'null'
          default: null
          description: replaces the backend's default words the target competes with (vocabulary_size
            of /v1/model)
          title: Vocabulary
        extra_words:
          items:
            type: string
          maxItems: 64
          title: Extra Words
          type: array
        return_maps:
          default: true
          description: 'include the confidence maps (the grid of /v1/model: rows × cols)'
          title: Return Maps
          type: boolean
        return_embeddings:
          default: false
          description: include the CLS image embeddings (embed_dim of /v1/model)
          title: Return Embeddings
          type: boolean
        top_words:
          default: 0
          description: include each patch's this many most likely vocabulary words (the target's competitors,
            from the softmax that makes the map); 0 = none
          maximum: 10
          minimum: 0
          title: Top Words
          type: integer
      title: RewardOptionsModel
      type: object
    RewardsRequest:
      additionalProperties: false
      description: Frames and what to look for (JSON form).
      examples:
      - frames:
        - raw: <base64 of 160*256*3 bytes>
          shape:
          - 160
          - 256
          - 3
        instruction: hunt a cow
        options:
          kernel: gaussian
          return_maps: true
      properties:
        instruction:
          anyOf:
          - maxLength: 1000
            type: string
          - type: 'null'
          default: null
          examples:
          - hunt a cow
          title: Instruction
        instructions:
          anyOf:
          - items:
              maxLength: 1000
              type: string
            maxItems: 4096
            type: array
          - type: 'null'
          default: null
          title: Instructions
        target:
          anyOf:
          - maxLength: 64
            type: string
          - type: 'null'
          default: null
          examples:
          - cow
          title: Target
        targets:
          anyOf:
          - items:
              maxLength: 64
              type: string
            maxItems: 4096
            type: array
          - type: 'null'
          default: null
          title: Targets
        options:
          $ref: '#/components/schemas/RewardOptionsModel'
        frames:
          description: frames, in order
          items:
            $ref: '#/components/schemas/FrameModel'
          maxItems: 4096
          minItems: 1
          title: Frames
          type: array
      required:
      - frames
      title: RewardsRequest
      type: object
    MineclipRewardsRequest:
      additionalProperties: false
      description: Windows of CLS embeddings (from ``return_embeddings``), oldest first (JSON form).
      properties:
        prompt:
          examples:
          - hunt a cow
          maxLength: 1000
          minLength: 1
          title: Prompt
          type: string
        negative_prompts:
          anyOf:
          - items:
              maxLength: 1000
              minLength: 1
              type: string
            maxItems: 255
            minItems: 1
            type: array
          - type: 'null'
          default: null
          description: 'default: the backend''s negative prompts (MineCLIP: COPL''s)'
          title: Negative Prompts
        embeddings:
          description: '[B][T][embed_dim]: T up to the backend''s video window, embed_dim of /v1/model'
          items:
            items:
              items:
                type: number
              maxItems: 2048
              type: array
            maxItems: 64
            type: array
          maxItems: 256
          minItems: 1
          title: Embeddings
          type: array
      required:
      - prompt
      - embeddings
      title: MineclipRewardsRequest
      type: object
    TargetsRequest:
      additionalProperties: false
      properties:
        instruction:
          examples:
          - obtain wool
          maxLength: 1000
          minLength: 1
          title: Instruction
          type: string
      required:
      - instruction
      title: TargetsRequest
      type: object
    VisualizeRequest:
      additionalProperties: false
      properties:
        frame:
          $ref: '#/components/schemas/FrameModel'
        instruction:
          anyOf:
          - maxLength: 1000
            type: string
          - type: 'null'
          default: null
          title: Instruction
        target:
          anyOf:
          - maxLength: 64
            type: string
          - type: 'null'
          default: null
          title: Target
        options:
          $ref: '#/components/schemas/RewardOptionsModel'
        scale:
          default: absolute
          description: 'colours: absolute = probability 0–1; auto = this map''s own min–max (the colour
            bar names the range)'
          enum:
          - absolute
          - auto
          title: Scale
          type: string
      required:
      - frame
      title: VisualizeRequest
      type: object

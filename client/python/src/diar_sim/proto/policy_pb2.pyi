from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ReplanReason(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    REPLAN_REASON_NONE: _ClassVar[ReplanReason]
    REPLAN_REASON_START: _ClassVar[ReplanReason]
    REPLAN_REASON_HORIZON: _ClassVar[ReplanReason]
    REPLAN_REASON_REVALUATION: _ClassVar[ReplanReason]
REPLAN_REASON_NONE: ReplanReason
REPLAN_REASON_START: ReplanReason
REPLAN_REASON_HORIZON: ReplanReason
REPLAN_REASON_REVALUATION: ReplanReason

class EpisodeOptions(_message.Message):
    __slots__ = ("num_samples", "sampler", "sampler_steps", "mode", "guidance_weight", "eta", "extra_steps", "revaluation_margin", "max_resamples", "check_after_plan", "min_steps_between", "reuse_steps", "q_ascent_steps", "q_ascent_step", "ranker", "q_ascent_when")
    NUM_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    SAMPLER_FIELD_NUMBER: _ClassVar[int]
    SAMPLER_STEPS_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    GUIDANCE_WEIGHT_FIELD_NUMBER: _ClassVar[int]
    ETA_FIELD_NUMBER: _ClassVar[int]
    EXTRA_STEPS_FIELD_NUMBER: _ClassVar[int]
    REVALUATION_MARGIN_FIELD_NUMBER: _ClassVar[int]
    MAX_RESAMPLES_FIELD_NUMBER: _ClassVar[int]
    CHECK_AFTER_PLAN_FIELD_NUMBER: _ClassVar[int]
    MIN_STEPS_BETWEEN_FIELD_NUMBER: _ClassVar[int]
    REUSE_STEPS_FIELD_NUMBER: _ClassVar[int]
    Q_ASCENT_STEPS_FIELD_NUMBER: _ClassVar[int]
    Q_ASCENT_STEP_FIELD_NUMBER: _ClassVar[int]
    RANKER_FIELD_NUMBER: _ClassVar[int]
    Q_ASCENT_WHEN_FIELD_NUMBER: _ClassVar[int]
    num_samples: int
    sampler: str
    sampler_steps: int
    mode: str
    guidance_weight: float
    eta: float
    extra_steps: int
    revaluation_margin: float
    max_resamples: int
    check_after_plan: bool
    min_steps_between: int
    reuse_steps: int
    q_ascent_steps: int
    q_ascent_step: float
    ranker: str
    q_ascent_when: str
    def __init__(self, num_samples: _Optional[int] = ..., sampler: _Optional[str] = ..., sampler_steps: _Optional[int] = ..., mode: _Optional[str] = ..., guidance_weight: _Optional[float] = ..., eta: _Optional[float] = ..., extra_steps: _Optional[int] = ..., revaluation_margin: _Optional[float] = ..., max_resamples: _Optional[int] = ..., check_after_plan: _Optional[bool] = ..., min_steps_between: _Optional[int] = ..., reuse_steps: _Optional[int] = ..., q_ascent_steps: _Optional[int] = ..., q_ascent_step: _Optional[float] = ..., ranker: _Optional[str] = ..., q_ascent_when: _Optional[str] = ...) -> None: ...

class ListModelsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListModelsResponse(_message.Message):
    __slots__ = ("models", "default_model")
    MODELS_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_MODEL_FIELD_NUMBER: _ClassVar[int]
    models: _containers.RepeatedCompositeFieldContainer[ModelInfo]
    default_model: str
    def __init__(self, models: _Optional[_Iterable[_Union[ModelInfo, _Mapping]]] = ..., default_model: _Optional[str] = ...) -> None: ...

class GetModelRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("name", "version", "obs_dim", "act_dim", "horizon", "latent_dim", "action_low", "action_high", "defaults", "diffusion_steps", "is_default", "random_weights", "dataset", "manifest_sha256", "loaded_at_unix_ms", "kind", "algorithm")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    OBS_DIM_FIELD_NUMBER: _ClassVar[int]
    ACT_DIM_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    LATENT_DIM_FIELD_NUMBER: _ClassVar[int]
    ACTION_LOW_FIELD_NUMBER: _ClassVar[int]
    ACTION_HIGH_FIELD_NUMBER: _ClassVar[int]
    DEFAULTS_FIELD_NUMBER: _ClassVar[int]
    DIFFUSION_STEPS_FIELD_NUMBER: _ClassVar[int]
    IS_DEFAULT_FIELD_NUMBER: _ClassVar[int]
    RANDOM_WEIGHTS_FIELD_NUMBER: _ClassVar[int]
    DATASET_FIELD_NUMBER: _ClassVar[int]
    MANIFEST_SHA256_FIELD_NUMBER: _ClassVar[int]
    LOADED_AT_UNIX_MS_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    ALGORITHM_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    obs_dim: int
    act_dim: int
    horizon: int
    latent_dim: int
    action_low: _containers.RepeatedScalarFieldContainer[float]
    action_high: _containers.RepeatedScalarFieldContainer[float]
    defaults: EpisodeOptions
    diffusion_steps: int
    is_default: bool
    random_weights: bool
    dataset: str
    manifest_sha256: str
    loaded_at_unix_ms: int
    kind: str
    algorithm: str
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ..., obs_dim: _Optional[int] = ..., act_dim: _Optional[int] = ..., horizon: _Optional[int] = ..., latent_dim: _Optional[int] = ..., action_low: _Optional[_Iterable[float]] = ..., action_high: _Optional[_Iterable[float]] = ..., defaults: _Optional[_Union[EpisodeOptions, _Mapping]] = ..., diffusion_steps: _Optional[int] = ..., is_default: _Optional[bool] = ..., random_weights: _Optional[bool] = ..., dataset: _Optional[str] = ..., manifest_sha256: _Optional[str] = ..., loaded_at_unix_ms: _Optional[int] = ..., kind: _Optional[str] = ..., algorithm: _Optional[str] = ...) -> None: ...

class StartEpisodeRequest(_message.Message):
    __slots__ = ("model", "seed", "options", "resumable")
    MODEL_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    RESUMABLE_FIELD_NUMBER: _ClassVar[int]
    model: str
    seed: int
    options: EpisodeOptions
    resumable: bool
    def __init__(self, model: _Optional[str] = ..., seed: _Optional[int] = ..., options: _Optional[_Union[EpisodeOptions, _Mapping]] = ..., resumable: _Optional[bool] = ...) -> None: ...

class ResumeEpisodeRequest(_message.Message):
    __slots__ = ("resume_token",)
    RESUME_TOKEN_FIELD_NUMBER: _ClassVar[int]
    resume_token: bytes
    def __init__(self, resume_token: _Optional[bytes] = ...) -> None: ...

class StartEpisodeResponse(_message.Message):
    __slots__ = ("episode_id", "model", "seed", "options", "idle_ttl_ms", "resume_token", "resume_token_ttl_ms")
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    IDLE_TTL_MS_FIELD_NUMBER: _ClassVar[int]
    RESUME_TOKEN_FIELD_NUMBER: _ClassVar[int]
    RESUME_TOKEN_TTL_MS_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    model: ModelInfo
    seed: int
    options: EpisodeOptions
    idle_ttl_ms: int
    resume_token: bytes
    resume_token_ttl_ms: int
    def __init__(self, episode_id: _Optional[str] = ..., model: _Optional[_Union[ModelInfo, _Mapping]] = ..., seed: _Optional[int] = ..., options: _Optional[_Union[EpisodeOptions, _Mapping]] = ..., idle_ttl_ms: _Optional[int] = ..., resume_token: _Optional[bytes] = ..., resume_token_ttl_ms: _Optional[int] = ...) -> None: ...

class ActRequest(_message.Message):
    __slots__ = ("episode_id", "observation", "step")
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    observation: _containers.RepeatedScalarFieldContainer[float]
    step: int
    def __init__(self, episode_id: _Optional[str] = ..., observation: _Optional[_Iterable[float]] = ..., step: _Optional[int] = ...) -> None: ...

class ActResponse(_message.Message):
    __slots__ = ("action", "replanned", "replan_reason", "v_current", "v_future", "q_best", "plan_step", "server_time_us", "resamples", "q_spread", "step", "episode_id", "model_version", "queue_time_us", "batch_size", "replayed", "resume_token")
    ACTION_FIELD_NUMBER: _ClassVar[int]
    REPLANNED_FIELD_NUMBER: _ClassVar[int]
    REPLAN_REASON_FIELD_NUMBER: _ClassVar[int]
    V_CURRENT_FIELD_NUMBER: _ClassVar[int]
    V_FUTURE_FIELD_NUMBER: _ClassVar[int]
    Q_BEST_FIELD_NUMBER: _ClassVar[int]
    PLAN_STEP_FIELD_NUMBER: _ClassVar[int]
    SERVER_TIME_US_FIELD_NUMBER: _ClassVar[int]
    RESAMPLES_FIELD_NUMBER: _ClassVar[int]
    Q_SPREAD_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    QUEUE_TIME_US_FIELD_NUMBER: _ClassVar[int]
    BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    REPLAYED_FIELD_NUMBER: _ClassVar[int]
    RESUME_TOKEN_FIELD_NUMBER: _ClassVar[int]
    action: _containers.RepeatedScalarFieldContainer[float]
    replanned: bool
    replan_reason: ReplanReason
    v_current: float
    v_future: float
    q_best: float
    plan_step: int
    server_time_us: int
    resamples: int
    q_spread: float
    step: int
    episode_id: str
    model_version: str
    queue_time_us: int
    batch_size: int
    replayed: bool
    resume_token: bytes
    def __init__(self, action: _Optional[_Iterable[float]] = ..., replanned: _Optional[bool] = ..., replan_reason: _Optional[_Union[ReplanReason, str]] = ..., v_current: _Optional[float] = ..., v_future: _Optional[float] = ..., q_best: _Optional[float] = ..., plan_step: _Optional[int] = ..., server_time_us: _Optional[int] = ..., resamples: _Optional[int] = ..., q_spread: _Optional[float] = ..., step: _Optional[int] = ..., episode_id: _Optional[str] = ..., model_version: _Optional[str] = ..., queue_time_us: _Optional[int] = ..., batch_size: _Optional[int] = ..., replayed: _Optional[bool] = ..., resume_token: _Optional[bytes] = ...) -> None: ...

class ActBatchRequest(_message.Message):
    __slots__ = ("requests",)
    REQUESTS_FIELD_NUMBER: _ClassVar[int]
    requests: _containers.RepeatedCompositeFieldContainer[ActRequest]
    def __init__(self, requests: _Optional[_Iterable[_Union[ActRequest, _Mapping]]] = ...) -> None: ...

class ActBatchResponse(_message.Message):
    __slots__ = ("responses",)
    RESPONSES_FIELD_NUMBER: _ClassVar[int]
    responses: _containers.RepeatedCompositeFieldContainer[ActResponse]
    def __init__(self, responses: _Optional[_Iterable[_Union[ActResponse, _Mapping]]] = ...) -> None: ...

class EpisodeRequest(_message.Message):
    __slots__ = ("start", "episode_id", "observation", "step", "resume_token")
    START_FIELD_NUMBER: _ClassVar[int]
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    RESUME_TOKEN_FIELD_NUMBER: _ClassVar[int]
    start: StartEpisodeRequest
    episode_id: str
    observation: _containers.RepeatedScalarFieldContainer[float]
    step: int
    resume_token: bytes
    def __init__(self, start: _Optional[_Union[StartEpisodeRequest, _Mapping]] = ..., episode_id: _Optional[str] = ..., observation: _Optional[_Iterable[float]] = ..., step: _Optional[int] = ..., resume_token: _Optional[bytes] = ...) -> None: ...

class GetEpisodeRequest(_message.Message):
    __slots__ = ("episode_id",)
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    def __init__(self, episode_id: _Optional[str] = ...) -> None: ...

class EndEpisodeRequest(_message.Message):
    __slots__ = ("episode_id",)
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    def __init__(self, episode_id: _Optional[str] = ...) -> None: ...

class ReplanCounts(_message.Message):
    __slots__ = ("start", "horizon", "revaluation")
    START_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    REVALUATION_FIELD_NUMBER: _ClassVar[int]
    start: int
    horizon: int
    revaluation: int
    def __init__(self, start: _Optional[int] = ..., horizon: _Optional[int] = ..., revaluation: _Optional[int] = ...) -> None: ...

class LatencyStats(_message.Message):
    __slots__ = ("count", "mean_us", "min_us", "p50_us", "p90_us", "p99_us", "max_us")
    COUNT_FIELD_NUMBER: _ClassVar[int]
    MEAN_US_FIELD_NUMBER: _ClassVar[int]
    MIN_US_FIELD_NUMBER: _ClassVar[int]
    P50_US_FIELD_NUMBER: _ClassVar[int]
    P90_US_FIELD_NUMBER: _ClassVar[int]
    P99_US_FIELD_NUMBER: _ClassVar[int]
    MAX_US_FIELD_NUMBER: _ClassVar[int]
    count: int
    mean_us: float
    min_us: int
    p50_us: int
    p90_us: int
    p99_us: int
    max_us: int
    def __init__(self, count: _Optional[int] = ..., mean_us: _Optional[float] = ..., min_us: _Optional[int] = ..., p50_us: _Optional[int] = ..., p90_us: _Optional[int] = ..., p99_us: _Optional[int] = ..., max_us: _Optional[int] = ...) -> None: ...

class EpisodeSummary(_message.Message):
    __slots__ = ("episode_id", "model", "model_version", "seed", "steps", "replans", "replans_by_reason", "resamples", "plans", "latency", "replan_latency", "plain_latency", "duration_ms", "resumes")
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    REPLANS_FIELD_NUMBER: _ClassVar[int]
    REPLANS_BY_REASON_FIELD_NUMBER: _ClassVar[int]
    RESAMPLES_FIELD_NUMBER: _ClassVar[int]
    PLANS_FIELD_NUMBER: _ClassVar[int]
    LATENCY_FIELD_NUMBER: _ClassVar[int]
    REPLAN_LATENCY_FIELD_NUMBER: _ClassVar[int]
    PLAIN_LATENCY_FIELD_NUMBER: _ClassVar[int]
    DURATION_MS_FIELD_NUMBER: _ClassVar[int]
    RESUMES_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    model: str
    model_version: str
    seed: int
    steps: int
    replans: int
    replans_by_reason: ReplanCounts
    resamples: int
    plans: int
    latency: LatencyStats
    replan_latency: LatencyStats
    plain_latency: LatencyStats
    duration_ms: int
    resumes: int
    def __init__(self, episode_id: _Optional[str] = ..., model: _Optional[str] = ..., model_version: _Optional[str] = ..., seed: _Optional[int] = ..., steps: _Optional[int] = ..., replans: _Optional[int] = ..., replans_by_reason: _Optional[_Union[ReplanCounts, _Mapping]] = ..., resamples: _Optional[int] = ..., plans: _Optional[int] = ..., latency: _Optional[_Union[LatencyStats, _Mapping]] = ..., replan_latency: _Optional[_Union[LatencyStats, _Mapping]] = ..., plain_latency: _Optional[_Union[LatencyStats, _Mapping]] = ..., duration_ms: _Optional[int] = ..., resumes: _Optional[int] = ...) -> None: ...

class PlanRequest(_message.Message):
    __slots__ = ("model", "observation", "num_samples", "top_k", "seed", "options")
    MODEL_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    NUM_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    model: str
    observation: _containers.RepeatedScalarFieldContainer[float]
    num_samples: int
    top_k: int
    seed: int
    options: EpisodeOptions
    def __init__(self, model: _Optional[str] = ..., observation: _Optional[_Iterable[float]] = ..., num_samples: _Optional[int] = ..., top_k: _Optional[int] = ..., seed: _Optional[int] = ..., options: _Optional[_Union[EpisodeOptions, _Mapping]] = ...) -> None: ...

class Candidate(_message.Message):
    __slots__ = ("index", "latent", "q")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    LATENT_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    index: int
    latent: _containers.RepeatedScalarFieldContainer[float]
    q: float
    def __init__(self, index: _Optional[int] = ..., latent: _Optional[_Iterable[float]] = ..., q: _Optional[float] = ...) -> None: ...

class PlanResponse(_message.Message):
    __slots__ = ("candidates", "best", "predicted_future_state", "v_future", "first_action", "q_spread", "num_samples", "model", "model_version", "server_time_us", "seed")
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    BEST_FIELD_NUMBER: _ClassVar[int]
    PREDICTED_FUTURE_STATE_FIELD_NUMBER: _ClassVar[int]
    V_FUTURE_FIELD_NUMBER: _ClassVar[int]
    FIRST_ACTION_FIELD_NUMBER: _ClassVar[int]
    Q_SPREAD_FIELD_NUMBER: _ClassVar[int]
    NUM_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SERVER_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    candidates: _containers.RepeatedCompositeFieldContainer[Candidate]
    best: Candidate
    predicted_future_state: _containers.RepeatedScalarFieldContainer[float]
    v_future: float
    first_action: _containers.RepeatedScalarFieldContainer[float]
    q_spread: float
    num_samples: int
    model: str
    model_version: str
    server_time_us: int
    seed: int
    def __init__(self, candidates: _Optional[_Iterable[_Union[Candidate, _Mapping]]] = ..., best: _Optional[_Union[Candidate, _Mapping]] = ..., predicted_future_state: _Optional[_Iterable[float]] = ..., v_future: _Optional[float] = ..., first_action: _Optional[_Iterable[float]] = ..., q_spread: _Optional[float] = ..., num_samples: _Optional[int] = ..., model: _Optional[str] = ..., model_version: _Optional[str] = ..., server_time_us: _Optional[int] = ..., seed: _Optional[int] = ...) -> None: ...

class ReloadModelsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ModelReload(_message.Message):
    __slots__ = ("name", "outcome", "version", "previous_version", "error")
    class Outcome(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        OUTCOME_UNSPECIFIED: _ClassVar[ModelReload.Outcome]
        OUTCOME_LOADED: _ClassVar[ModelReload.Outcome]
        OUTCOME_UNCHANGED: _ClassVar[ModelReload.Outcome]
        OUTCOME_REMOVED: _ClassVar[ModelReload.Outcome]
        OUTCOME_FAILED: _ClassVar[ModelReload.Outcome]
    OUTCOME_UNSPECIFIED: ModelReload.Outcome
    OUTCOME_LOADED: ModelReload.Outcome
    OUTCOME_UNCHANGED: ModelReload.Outcome
    OUTCOME_REMOVED: ModelReload.Outcome
    OUTCOME_FAILED: ModelReload.Outcome
    NAME_FIELD_NUMBER: _ClassVar[int]
    OUTCOME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    PREVIOUS_VERSION_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    name: str
    outcome: ModelReload.Outcome
    version: str
    previous_version: str
    error: str
    def __init__(self, name: _Optional[str] = ..., outcome: _Optional[_Union[ModelReload.Outcome, str]] = ..., version: _Optional[str] = ..., previous_version: _Optional[str] = ..., error: _Optional[str] = ...) -> None: ...

class ReloadModelsResponse(_message.Message):
    __slots__ = ("results", "default_model")
    RESULTS_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_MODEL_FIELD_NUMBER: _ClassVar[int]
    results: _containers.RepeatedCompositeFieldContainer[ModelReload]
    default_model: str
    def __init__(self, results: _Optional[_Iterable[_Union[ModelReload, _Mapping]]] = ..., default_model: _Optional[str] = ...) -> None: ...

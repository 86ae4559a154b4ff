"""The pipeline's configuration: one TOML file parsed once, validated with messages naming the key.

    [dataset]     DatasetConfig fields (Metaworld, collected), or ``imported = "<name>"`` (+ optional
                  ``cameras``) for a dataset brought in with ``pi2vec import``
    [zoo]         ZooConfig fields (bc_runs as [[zoo.bc_runs]] tables); task defaults to the first dataset
                  task; ``enabled = false`` (or an imported dataset) leaves the built-in zoo out
    [ground_truth] episodes, seed, max_episode_steps
    [[encoders]]  EncoderConfig fields (name required)
    [features]    pca_components, variants
    [successor]   preset ("lstd", the default | "fast" | "paper") and SFConfig overrides
    [evaluation]  folds, repeats, seed, canonical_seed, canonical_states, alpha, answer, predictor, inner_repeats,
                  prefer_estimates, inner_criterion, action_error, prefer_margin, error_rank_weight, fqe, offline,
                  demonstrations
    [selection]   budget, rule, beta, prior, level, neighbours, calibrate (intervals and `pi2vec next`)
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from flows.presets import DEFAULT_SUCCESSOR_PRESET
from pi2vec_domains.registry import DatasetConfig
from pi2vec_core.action_error import demonstration_mark
from pi2vec_core.encoders import VARIANTS, EncoderConfig
from pi2vec_core.ranking import SelectionConfig
from pi2vec_core.study import (StudyConfig, check_action_error, check_answer, check_error_rank_weight, check_inner_cv,
                               check_prefer_margin)
from pi2vec_core.successor import SFConfig
from pi2vec_domains.registry import BCRun, ZooConfig


@dataclass(frozen=True)
class ImportedDatasetConfig:
    """A dataset imported with ``pi2vec import ... --name <imported>`` (no simulator, no built-in zoo).

    Attributes:
      imported: the name given at import.
      cameras: the views the image encoders see (empty: every camera the dataset has).
    """

    imported: str
    cameras: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.imported:
            raise ValueError("dataset.imported is empty: give the name used with `pi2vec import --name`")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class GroundTruthConfig:
    """Attributes: episodes per policy, seed, and the episode cap of the online rollouts."""

    episodes: int = 5
    seed: int = 0
    max_episode_steps: int = 500

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"ground_truth.episodes={self.episodes}: must be at least 1")
        if not 1 <= self.max_episode_steps <= 500:
            raise ValueError(f"ground_truth.max_episode_steps={self.max_episode_steps}: must be in 1..500")


@dataclass(frozen=True)
class FeatureStageConfig:
    """Attributes: PCA target dimension (0 or None: keep φ; TOML has no null) and the cumulant variants."""

    pca_components: int | None = 16
    variants: tuple[str, ...] = ("phi", "delta")

    def __post_init__(self) -> None:
        if self.pca_components == 0:
            object.__setattr__(self, "pca_components", None)
        if self.pca_components is not None and self.pca_components < 0:
            raise ValueError(f"features.pca_components={self.pca_components}: must be >= 1, or 0 to keep φ unreduced")
        bad = [v for v in self.variants if v not in VARIANTS]
        if bad or not self.variants:
            raise ValueError(f"features.variants={list(self.variants)}: choose from {list(VARIANTS)}")


CANONICAL_STATES = ("uniform", "first")


@dataclass(frozen=True)
class EvaluationConfig:
    """Attributes: CV folds/repeats/seed, D_can seed and sampling, ridge alpha, the answer rule
    (``pi2vec_core.study.ANSWERS``: which representations the ranking chooses among), its predictor
    ("ridge" or "gp": the GP's posterior mean), and which baselines run.

    ``canonical_states``: "uniform" (one state per trajectory at random, the paper's default) or
    "first" (each trajectory's first state: the paper's coverage ablation).
    ``demonstrations``: the episodes whose logged actions the action-MSE baseline compares each policy's
    with (empty: the dataset's mark from `pi2vec import --demonstrations`, else every episode).
    """

    # the study's fields take the method's defaults: one set of defaults (StudyConfig's)
    folds: int = StudyConfig.folds
    repeats: int = StudyConfig.repeats
    seed: int = StudyConfig.seed
    canonical_seed: int = 0
    canonical_states: str = "uniform"
    alpha: float = StudyConfig.alpha
    answer: str = StudyConfig.answer
    predictor: str = StudyConfig.predictor
    inner_repeats: int = StudyConfig.inner_repeats
    prefer_estimates: bool = StudyConfig.prefer_estimates
    inner_criterion: str = StudyConfig.inner_criterion
    action_error: str = StudyConfig.action_error
    prefer_margin: float = StudyConfig.prefer_margin
    error_rank_weight: float = StudyConfig.error_rank_weight
    fqe: bool = True
    offline: bool = True
    demonstrations: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if any(episode < 0 for episode in self.demonstrations):
            raise ValueError(f"evaluation.demonstrations={list(self.demonstrations)}: episode ids are >= 0")
        if self.folds < 2:
            raise ValueError(f"evaluation.folds={self.folds}: cross-validation needs at least 2 folds")
        if self.repeats < 1:
            raise ValueError(f"evaluation.repeats={self.repeats}: must be at least 1")
        if self.alpha < 0:
            raise ValueError(f"evaluation.alpha={self.alpha}: must be >= 0")
        check_answer(self.answer, self.predictor, "evaluation.")
        check_inner_cv(self.inner_repeats, self.inner_criterion, "evaluation.")
        check_action_error(self.action_error, "evaluation.")
        check_prefer_margin(self.prefer_margin, "evaluation.")
        check_error_rank_weight(self.error_rank_weight, "evaluation.")
        if self.canonical_states not in CANONICAL_STATES:
            raise ValueError(f"evaluation.canonical_states={self.canonical_states!r}: choose from {list(CANONICAL_STATES)}")

    @property
    def study(self) -> StudyConfig:
        """The cross-validation and answer settings, as the method takes them."""
        return StudyConfig(self.folds, self.repeats, self.seed, self.alpha, self.answer, self.predictor,
                           self.inner_repeats, self.prefer_estimates, self.inner_criterion, self.action_error,
                           self.prefer_margin, self.error_rank_weight)

    @property
    def canonical(self) -> dict:
        """How D_can is drawn, as the training and aggregation tasks take it."""
        return {"seed": self.canonical_seed, "first_state_only": self.canonical_states == "first"}

    def demonstration_episodes(self, marked: Sequence[int] | None) -> tuple[list[int] | None, str]:
        """(episodes, where the mark came from) for the action-MSE baseline, given the episodes the
        dataset's import marked (``DatasetRef.demonstrations``; None: none)."""
        return demonstration_mark(self.demonstrations, marked)

    def catalog_key(self, dataset_key: str) -> str:
        """Key of this D_can's Ψ/baseline rows: a store may hold several D_can of one dataset."""
        return f"{dataset_key}-{'first' if self.canonical_states == 'first' else f'u{self.canonical_seed}'}"


@dataclass(frozen=True)
class PipelineConfig:
    """The whole run. ``zoo`` is None when the built-in zoo is off; ``setting`` names the
    (dataset, task) the policies are ranked in (camera-input policies get a setting per camera set)."""

    dataset: DatasetConfig | ImportedDatasetConfig
    zoo: ZooConfig | None
    ground_truth: GroundTruthConfig
    encoders: tuple[EncoderConfig, ...]
    features: FeatureStageConfig
    successor: SFConfig
    evaluation: EvaluationConfig
    checkpoints: tuple[str, ...] = field(default=())
    selection: SelectionConfig = field(default_factory=SelectionConfig)

    def __post_init__(self) -> None:
        if not self.encoders:
            raise ValueError("[[encoders]] is empty: list at least one encoder, e.g. name = \"state\"")
        labels = [encoder_label(e) for e in self.encoders]
        if len(set(labels)) != len(labels):
            raise ValueError(f"[[encoders]] lists the same encoder twice: {labels}")
        if self.zoo is None and not self.checkpoints and self.imported is None:
            raise ValueError("[zoo] enabled = false and no checkpoints listed: there is nothing to rank; list "
                             "checkpoints = [...] or add them with `pi2vec add`")
        if self.zoo is not None and not self.checkpoints and self.zoo.size < self.evaluation.folds:
            raise ValueError(
                f"evaluation.folds={self.evaluation.folds} exceeds the zoo's {self.zoo.size} measured policies: lower folds"
            )
        # with checkpoints, measured returns may come from sidecars, a returns CSV or `pi2vec measure`:
        # the pipeline counts them per setting before anything trains
        for encoder in self.encoders:
            if encoder.name != "state" and self.imported is None and not self.dataset.cameras:
                raise ValueError(f"encoder {encoder.name!r} needs images: set dataset.cameras")

    @property
    def imported(self) -> str | None:
        """The imported dataset's name, or None for a collected (Metaworld) dataset."""
        return self.dataset.imported if isinstance(self.dataset, ImportedDatasetConfig) else None

    @property
    def setting(self) -> str:
        """The base setting: the Metaworld task, or the imported dataset's name."""
        if self.imported is not None:
            return self.imported
        return self.zoo.task if self.zoo is not None else self.dataset.tasks[0]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def encoder_label(config: EncoderConfig) -> str:
    """Short name of an encoder in tables: 'state', 'random', 'clip', or 'clip:<model>' when not the default."""
    default = dataclasses.replace(config, model=None).resolved_model
    return config.name if config.model in (None, default) else f"{config.name}:{config.model}"


def _build(cls, values: Any, section: str):
    if not isinstance(values, dict):
        raise ValueError(f"[{section}] must be a table, got {type(values).__name__}")
    hints = get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown key(s) {', '.join(f'{section}.{k}' for k in unknown)}; known keys: {sorted(known)}")
    required = [f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [k for k in required if k not in values]
    if missing:
        raise ValueError(f"{section} is missing required key(s) {missing}")
    kwargs = {}
    for key, value in values.items():
        kwargs[key] = _coerce(hints[key], value, f"{section}.{key}")
    try:
        return cls(**kwargs)
    except ValueError as error:
        message = str(error)
        raise ValueError(message if section in message else f"[{section}] {message}") from None


def _coerce(hint, value, where: str):
    origin, args = get_origin(hint), get_args(hint)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where} must be a list, got {value!r}")
        item = args[0]
        if item is BCRun:
            return tuple(_build(BCRun, v, f"{where}[{i}]") for i, v in enumerate(value))
        return tuple(_coerce(item, v, f"{where}[{i}]") for i, v in enumerate(value))
    if type(None) in args:  # Optional[X]
        inner = next(a for a in args if a is not type(None))
        return None if value is None else _coerce(inner, value, where)
    expected = {int: (int,), float: (int, float), str: (str,), bool: (bool,)}.get(hint)
    if expected is None:
        return value
    if isinstance(value, bool) and hint is not bool or not isinstance(value, expected):
        raise ValueError(f"{where} must be {hint.__name__}, got {type(value).__name__} {value!r}")
    return float(value) if hint is float else value


SECTIONS = ("dataset", "zoo", "ground_truth", "encoders", "features", "successor", "evaluation", "checkpoints",
            "selection")


def parse_config(values: dict) -> PipelineConfig:
    """Build and validate the pipeline config from a parsed TOML document."""
    unknown = sorted(set(values) - set(SECTIONS))
    if unknown:
        raise ValueError(f"unknown section(s) {unknown}; known sections: {list(SECTIONS)}")
    dataset_values = values.get("dataset", {})
    zoo_values = dict(values.get("zoo", {}))
    zoo_enabled = zoo_values.pop("enabled", True)
    if not isinstance(zoo_enabled, bool):
        raise ValueError(f"zoo.enabled must be true or false, got {zoo_enabled!r}")
    if isinstance(dataset_values, dict) and "imported" in dataset_values:
        dataset = _build(ImportedDatasetConfig, dataset_values, "dataset")
        if zoo_values and zoo_enabled:
            raise ValueError("[zoo] trains Metaworld policies and needs a collected Metaworld dataset; with "
                             "dataset.imported, remove [zoo] (or set enabled = false) and list your checkpoints")
        zoo = None
    else:
        dataset = _build(DatasetConfig, dataset_values, "dataset")
        zoo_values.setdefault("task", dataset.tasks[0])
        zoo = _build(ZooConfig, zoo_values, "zoo") if zoo_enabled else None
    encoders_values = values.get("encoders", [{"name": "state"}])
    if not isinstance(encoders_values, list):
        raise ValueError("encoders must be an array of tables: [[encoders]] name = \"state\"")
    encoders = []
    for i, entry in enumerate(encoders_values):
        if not isinstance(entry, dict) or "name" not in entry:
            raise ValueError(f"encoders[{i}] needs a name, e.g. name = \"random\"")
        encoders.append(_build(EncoderConfig, entry, f"encoders[{i}]"))
    successor_values = dict(values.get("successor", {}))
    preset = successor_values.pop("preset", DEFAULT_SUCCESSOR_PRESET)
    presets = {"fast": SFConfig.fast, "paper": SFConfig.paper, "lstd": SFConfig.lstd}
    if preset not in presets:
        raise ValueError(f"successor.preset={preset!r}: choose one of {sorted(presets)}")
    base = presets[preset]()
    overrides = _build(SFConfig, {**base.to_dict(), **successor_values}, "successor")
    checkpoints = values.get("checkpoints", [])
    if not isinstance(checkpoints, list) or not all(isinstance(c, str) for c in checkpoints):
        raise ValueError("checkpoints must be a list of paths or expert specs")
    return PipelineConfig(
        dataset=dataset,
        zoo=zoo,
        ground_truth=_build(GroundTruthConfig, values.get("ground_truth", {}), "ground_truth"),
        encoders=tuple(encoders),
        features=_build(FeatureStageConfig, values.get("features", {}), "features"),
        successor=overrides,
        evaluation=_build(EvaluationConfig, values.get("evaluation", {}), "evaluation"),
        checkpoints=tuple(checkpoints),
        selection=_build(SelectionConfig, values.get("selection", {}), "selection"),
    )


def load_config(path: str | Path) -> PipelineConfig:
    """Read and validate a TOML config file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {str(path)!r} does not exist; start from configs/quickstart.toml")
    try:
        values = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"config file {str(path)!r} is not valid TOML: {error}") from None
    try:
        return parse_config(values)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None

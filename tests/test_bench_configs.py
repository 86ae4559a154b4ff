"""The study and ablation scripts' generated configs stay valid pipeline configs at every scale."""

import sys
import tomllib
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from study_common import SCALES, TASKS, average_table, oracle_best_phi, setting_config, toml_text  # noqa: E402

from flows.config import parse_config  # noqa: E402


@pytest.mark.parametrize("scale", sorted(SCALES))
def test_generated_configs_parse(scale):
    for task in TASKS:
        values = setting_config(task, scale, weights={"clip": "/w/clip.pt"}, checkpoints=["/c/a.pt"],
                                evaluation={"canonical_states": "first"}, dataset={"behaviour": "expert"})
        checkpoints = values.pop("checkpoints")
        config = parse_config({**tomllib.loads(toml_text(values)), "checkpoints": checkpoints})
        assert config.zoo.task == task and config.dataset.cameras == ("corner", "corner2", "topview")
        assert [e.name for e in config.encoders] == ["state", "random", "clip"]
        assert config.evaluation.canonical["first_state_only"] and config.checkpoints == ("/c/a.pt",)
        paper = scale == "paper"
        assert (config.features.pca_components is None) == paper
        assert (config.successor.head == "categorical" and config.successor.max_steps == 50_000) == paper


def test_paper_best_phi_is_the_lowest_regret_encoder_and_the_average_spans_settings():
    a = {"Actions": {"nmae": 0.2, "spearman": 0.8, "regret_at_1": 0.1},
         "π2vec state": {"nmae": 0.3, "spearman": 0.5, "regret_at_1": 0.4},
         "π2vec random": {"nmae": 0.4, "spearman": 0.6, "regret_at_1": 0.2},
         "π2vec BEST-φ": {"nmae": 0.1, "spearman": 0.9, "regret_at_1": 0.0},
         "π2vec state ⊕ Actions": {"nmae": 0.1, "spearman": 0.9, "regret_at_1": 0.0},
         "π2vec answer (best-of-all)": {"nmae": 0.1, "spearman": 0.9, "regret_at_1": 0.0}}
    # Actions, our BEST-φ, our answer and the joined representations are not candidates
    assert oracle_best_phi(a) == a["π2vec random"]
    b = {**a, "π2vec state": {"nmae": 0.5, "spearman": 0.7, "regret_at_1": 0.6}}
    table = average_table([a, b])
    # settings from before Pearson r and MMRV existed: their cells are n/a, the others still averaged
    assert "| π2vec state | 0.400 ± 0.196 | 0.600 ± 0.196 | 0.500 ± 0.196 | n/a | n/a | 2 |" in table


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[1] / "bench" / "configs").glob("*.toml")))
def test_the_benchmarks_committed_configs_parse(path):
    config = parse_config(tomllib.loads(path.read_text()))
    assert config.dataset.tasks and config.encoders
